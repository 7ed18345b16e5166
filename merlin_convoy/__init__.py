"""Circular convoy protection of a moving target (dissertation Ch. 5).

Not implemented yet: this package is reserved for the cosine-Kuramoto
balanced deployment (5.7) and the parameterized MPC (Alg. 2 and 3).  Nothing
here is importable as a controller; see the README's status section.
"""
