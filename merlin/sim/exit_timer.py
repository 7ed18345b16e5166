"""
End the process with a chosen exit code after a deadline, from a C thread.

A Python thread cannot bound a C call that holds the GIL (the Fast DDS 2.14
writer-deletion deadlock, :func:`merlin.sim.runner.teardown_dds`), and
:mod:`faulthandler`'s watchdog, a C thread, can only end the process with
exit code 1.  :class:`ExitTimer` arms a POSIX timer (``timer_create``) whose
notification is ``SIGEV_THREAD`` with libc's ``_exit`` as the function and the
exit code as its value: at the deadline glibc calls ``_exit(code)`` on a thread
of its own, which needs no GIL and runs no Python.  Nothing is flushed or
destroyed then, so flush first.

Linux with glibc only: where ``timer_create`` or ``_exit`` cannot be found,
:meth:`ExitTimer.arm` raises :class:`OSError` and the caller falls back.
"""
import ctypes
import ctypes.util
import os

CLOCK_MONOTONIC = 1            # <time.h>
SIGEV_THREAD = 2               # <signal.h>
_SIGEVENT_SIZE = 64            # glibc __SIGEV_MAX_SIZE [bytes]


class _Sigval(ctypes.Union):
    _fields_ = [('sival_int', ctypes.c_int), ('sival_ptr', ctypes.c_void_p)]


class _Sigevent(ctypes.Structure):
    _fields_ = [('sigev_value', _Sigval),
                ('sigev_signo', ctypes.c_int),
                ('sigev_notify', ctypes.c_int),
                ('sigev_notify_function', ctypes.c_void_p),
                ('sigev_notify_attributes', ctypes.c_void_p)]


class _SigeventPadded(ctypes.Union):
    # the kernel and glibc read a whole 64-byte struct sigevent
    _fields_ = [('ev', _Sigevent), ('_size', ctypes.c_byte * _SIGEVENT_SIZE)]


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [('it_interval', _Timespec), ('it_value', _Timespec)]


def _libc():
    """Return the C library holding ``timer_create`` (libc since glibc 2.34, else librt)."""
    libc = ctypes.CDLL(None, use_errno=True)
    rt = libc
    if not hasattr(libc, 'timer_create'):
        name = ctypes.util.find_library('rt')
        if name is None:
            raise OSError('no timer_create in this C library')
        rt = ctypes.CDLL(name, use_errno=True)
    rt.timer_create.argtypes = [ctypes.c_int, ctypes.POINTER(_SigeventPadded),
                                ctypes.POINTER(ctypes.c_void_p)]
    rt.timer_settime.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(_Itimerspec),
                                 ctypes.c_void_p]
    rt.timer_delete.argtypes = [ctypes.c_void_p]
    return libc, rt


class ExitTimer:
    """
    ``_exit(code)`` at ``seconds`` after :meth:`arm`, unless :meth:`cancel` comes first.

    Parameters
    ----------
    seconds : float
        Deadline after :meth:`arm` [s], > 0.
    code : int
        Exit code the process ends with, 0-255.

    """

    def __init__(self, seconds, code):
        if not seconds > 0:
            raise ValueError(f'seconds = {seconds!r} must be > 0')
        if not 0 <= int(code) <= 255:
            raise ValueError(f'code = {code!r} must lie in [0, 255]')
        self.seconds = float(seconds)
        self.code = int(code)
        self._timer = None
        self._rt = None

    def arm(self):
        """Start the timer; raise :class:`OSError` where the C library cannot."""
        libc, rt = _libc()
        ev = _SigeventPadded()
        ev.ev.sigev_notify = SIGEV_THREAD
        # the whole word, not sival_int: _exit reads the int from the register
        # the union arrives in, on either byte order
        ev.ev.sigev_value.sival_ptr = self.code
        ev.ev.sigev_notify_function = ctypes.cast(libc._exit, ctypes.c_void_p).value
        timer = ctypes.c_void_p()
        if rt.timer_create(CLOCK_MONOTONIC, ctypes.byref(ev), ctypes.byref(timer)) != 0:
            raise OSError(ctypes.get_errno(), 'timer_create: ' + os.strerror(ctypes.get_errno()))
        sec = int(self.seconds)
        nsec = min(int(round((self.seconds - sec) * 1e9)), 999_999_999)      # [ns]
        spec = _Itimerspec(it_value=_Timespec(sec, nsec))
        if rt.timer_settime(timer, 0, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            rt.timer_delete(timer)
            raise OSError(err, 'timer_settime: ' + os.strerror(err))
        self._timer, self._rt = timer, rt
        return self

    def cancel(self):
        """Delete the timer: the process goes on."""
        if self._timer is not None:
            self._rt.timer_delete(self._timer)
            self._timer = None
