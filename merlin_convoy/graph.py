"""
Formation graphs for the readiness analysis (dissertation Ch. 4, Fig. 4.1).

Node numbering (used everywhere in :mod:`merlin_convoy.readiness`):
followers ``0 .. N_f - 1`` sit counter-clockwise on a circle of radius
``R`` at the polar angles ``alpha_i = 2 pi i / N_f``; the leader is node
``N_f`` (the dissertation's agent ``N = N_f + 1``) at the centre.  An
edge ``k = (i, j)`` is oriented from its tail ``i`` to its head ``j``.

Edge-list files (``merlin readiness --edges FILE``) hold one edge per
line, ``i j`` or ``i j c_ij``: two node indices (``0 .. N_f - 1`` for the
followers, ``N_f`` or ``L`` for the leader) and an optional weight
``c_ij > 0`` (default 1).  Blank lines and text after ``#`` are ignored.
The rest length ``d_ij`` of every edge is its length in the initial ring
configuration ``x*`` (4.8), (4.23).
"""
import math

import numpy as np


def ring_positions(n_followers, radius):
    """
    Place the initial configuration ``x*`` (4.23): followers on the circle, leader in the centre.

    Parameters
    ----------
    n_followers : int
        ``N_f >= 1``.
    radius : float
        Circle radius ``R > 0`` [m].

    Returns
    -------
    ndarray, shape (N_f + 1, 2)
        Rows ``x_i* = R [cos alpha_i, sin alpha_i]``, ``alpha_i = 2 pi i / N_f``,
        and the leader ``x_l* = 0`` last [m].

    """
    alpha = 2.0 * math.pi * np.arange(n_followers) / n_followers  # [rad]
    pos = np.zeros((n_followers + 1, 2))
    pos[:-1, 0] = radius * np.cos(alpha)
    pos[:-1, 1] = radius * np.sin(alpha)
    return pos


def ring_with_spokes(n_followers):
    """
    Edge list of Fig. 4.1: each follower to its two ring neighbours and to the leader.

    Returns
    -------
    ndarray of int, shape (M, 2)
        Ring edges ``(i, i + 1 mod N_f)`` then spokes ``(i, N_f)``;
        ``M = 2 N_f``.  Needs ``N_f >= 3`` (for ``N_f = 2`` the two ring
        edges would coincide).

    """
    if n_followers < 3:
        raise ValueError(f'ring with spokes needs n_followers >= 3, got {n_followers}')
    i = np.arange(n_followers)
    ring = np.stack([i, (i + 1) % n_followers], axis=1)
    spokes = np.stack([i, np.full(n_followers, n_followers)], axis=1)
    return np.concatenate([ring, spokes]).astype(int)


def incidence_matrix(edges, n_nodes):
    """
    Incidence matrix ``D`` of (2.13): ``-1`` at the tail, ``+1`` at the head of each edge.

    Parameters
    ----------
    edges : array_like of int, shape (M, 2)
        Oriented edges ``(tail, head)``.
    n_nodes : int
        ``N``.

    Returns
    -------
    ndarray, shape (N, M)

    """
    edges = np.asarray(edges, dtype=int)
    D = np.zeros((n_nodes, len(edges)))
    k = np.arange(len(edges))
    D[edges[:, 0], k] = -1.0                       # Eq. (2.13): v_i is the tail of e_k
    D[edges[:, 1], k] = 1.0                        # Eq. (2.13): v_j is the head of e_k
    return D


def rest_lengths(edges, positions):
    """``d_ij = ||x_i* - x_j*||`` for every edge (the target set X* of (4.8)) [m]."""
    edges = np.asarray(edges, dtype=int)
    return np.linalg.norm(positions[edges[:, 0]] - positions[edges[:, 1]], axis=1)


def connected_to(edges, n_nodes, root):
    """Boolean mask of the nodes joined to ``root`` by a path of edges (either direction)."""
    adj = [[] for _ in range(n_nodes)]
    for i, j in np.asarray(edges, dtype=int):
        adj[i].append(j)
        adj[j].append(i)
    seen = np.zeros(n_nodes, dtype=bool)
    stack = [root]
    seen[root] = True
    while stack:
        for j in adj[stack.pop()]:
            if not seen[j]:
                seen[j] = True
                stack.append(j)
    return seen


def check_edges(edges, weights, n_followers, source='edges'):
    """
    Validate an edge list over ``N_f`` followers plus the leader.

    Raises ``ValueError`` naming the problem.

    Refused: indices outside ``0 .. N_f``, self-loops, repeated edges (either
    orientation), weights that are not finite and ``> 0``, and graphs in which
    some follower has no path to the leader (it could never react to the
    leader's jump (4.24), so J would not depend on its heading).
    Returns ``(edges, weights)`` as arrays.
    """
    edges = np.asarray(edges, dtype=int)
    weights = np.asarray(weights, dtype=float)
    if edges.ndim != 2 or edges.shape[1] != 2 or len(edges) == 0:
        raise ValueError(f'{source}: needs at least one edge (i, j)')
    n_nodes = n_followers + 1
    bad = (edges < 0) | (edges >= n_nodes)
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        raise ValueError(f'{source}: edge {k + 1} ({edges[k, 0]}, {edges[k, 1]}) has a node '
                         f'outside 0..{n_followers} (followers 0..{n_followers - 1}, '
                         f'leader {n_followers})')
    seen = set()
    for k, (i, j) in enumerate(edges):
        if i == j:
            raise ValueError(f'{source}: edge {k + 1} ({i}, {j}) is a self-loop')
        key = (min(i, j), max(i, j))
        if key in seen:
            raise ValueError(f'{source}: edge {k + 1} ({i}, {j}) is repeated')
        seen.add(key)
    if weights.shape != (len(edges),) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
        raise ValueError(f'{source}: every weight c_ij must be finite and > 0')
    reach = connected_to(edges, n_nodes, n_followers)
    if not reach.all():
        lost = ', '.join(str(i) for i in np.flatnonzero(~reach))
        raise ValueError(f'{source}: follower(s) {lost} have no path to the leader {n_followers}')
    return edges, weights


def parse_edge_list(text, n_followers, source='edge list'):
    """Parse edge-list text (format in the module docstring) into ``(edges, weights)``."""
    edges, weights = [], []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        fields = line.replace(',', ' ').split()
        if len(fields) not in (2, 3):
            raise ValueError(f'{source}:{lineno}: expected "i j" or "i j c_ij", got {line!r}')
        try:
            ij = [n_followers if f.upper() == 'L' else int(f) for f in fields[:2]]
            c = float(fields[2]) if len(fields) == 3 else 1.0
        except ValueError:
            raise ValueError(f'{source}:{lineno}: expected integers (or L) and a number, '
                             f'got {line!r}') from None
        if not (math.isfinite(c) and c > 0):
            raise ValueError(f'{source}:{lineno}: weight c_ij must be finite and > 0, got {c}')
        edges.append(ij)
        weights.append(c)
    if not edges:
        raise ValueError(f'{source}: no edges')
    return check_edges(np.array(edges, dtype=int), np.array(weights), n_followers, source)


def load_edge_list(path, n_followers):
    """Read an edge-list file (format in the module docstring); returns ``(edges, weights)``."""
    with open(path, encoding='utf-8') as fh:
        return parse_edge_list(fh.read(), n_followers, source=str(path))
