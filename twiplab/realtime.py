"""Real-time scheduling of the control loop, as ros2_control gives it: SCHED_FIFO, CPU affinity, mlockall.

Each request is granted or refused by the kernel, and the host says which at start (never silently):
`run.realtime: {priority: 80, cpu: 1, lock_memory: true}`. The loop's helper threads (the log writer's)
get SCHED_FIFO one priority below the loop, on its CPU: they run only while the loop waits, and nothing
else on the machine preempts them while they hold the interpreter lock the loop needs next (an ordinary
thread preempted there would stall the loop for as long as the other process runs). A request that is
refused does not stop the run;
the reason names what is missing (no root or CAP_SYS_NICE, RLIMIT_RTPRIO, RLIMIT_MEMLOCK, a CPU that does
not exist). `restore()` puts everything back when the loop ends. Linux only; elsewhere each request is
refused with that reason.

The garbage collector is the daemon's: it freezes what exists after start-up and collects only the young
generation right after a Command went out.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import resource
from dataclasses import dataclass, field

_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclass(frozen=True)
class Grant:
    """The kernel's answer to one request."""

    what: str  # "SCHED_FIFO priority 80", "CPU affinity {1}", "mlockall"
    granted: bool
    reason: str = ""  # why it was refused

    def line(self) -> str:
        return f"realtime: {self.what}: " + ("granted" if self.granted else f"refused ({self.reason})")


@dataclass
class RealtimeState:
    """What `apply` changed, so `restore` can undo it."""

    grants: list[Grant] = field(default_factory=list)
    _policy: tuple[int, int] | None = None  # (policy, priority) before
    _affinity: set[int] | None = None
    _locked: bool = False

    @property
    def pinned(self) -> bool:
        """The loop was granted its CPU affinity (``run.realtime.cpu``): a core of its own."""
        return self._affinity is not None

    def restore(self) -> None:
        if self._policy is not None:
            try:
                os.sched_setscheduler(0, self._policy[0], os.sched_param(self._policy[1]))
            except OSError:
                pass
            self._policy = None
        if self._affinity is not None:
            try:
                os.sched_setaffinity(0, self._affinity)
            except OSError:
                pass
            self._affinity = None
        if self._locked:
            _libc().munlockall()
            self._locked = False


_PR_GET_TIMERSLACK = 30  # prctl(2)
DEFAULT_TIMER_SLACK_S = 50e-6  # Linux's default timer slack of a thread (assumed where it cannot be read)


def select_slack_s() -> float:
    """How much later than its timeout a ``select`` of the calling thread may return, at most: none for a
    real-time thread (SCHED_FIFO, SCHED_RR), else its timer slack (Linux ``fs/select.c``; 50 µs by default,
    ``prctl(PR_GET_TIMERSLACK)``). For the timeouts of :mod:`twiplab.session`'s short waits (< 1 ms) the
    other term of the kernel's estimate, 0.1 % of the timeout, is below 1 µs."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        return 0.0
    try:
        slack_ns = int(_libc().prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):  # (not Linux)
        return DEFAULT_TIMER_SLACK_S
    return slack_ns * 1e-9 if slack_ns >= 0 else DEFAULT_TIMER_SLACK_S


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def _why_no_rtprio(priority: int, err: int) -> str:
    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    if err == errno.EPERM:
        if os.geteuid() != 0 and soft < priority:
            return (
                f"not root and RLIMIT_RTPRIO is {soft} < {priority}: run as root, or raise rtprio "
                "for this user (/etc/security/limits.d)"
            )
        return "permission denied (no CAP_SYS_NICE in this container or session)"
    return os.strerror(err)


def _why_no_mlock(err: int) -> str:
    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    limit = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft // 1024} KiB"
    if err in (errno.ENOMEM, errno.EPERM):
        return f"RLIMIT_MEMLOCK is {limit}: run as root, or raise memlock for this user"
    return os.strerror(err)


def apply(priority: int | None, cpu: int | None, lock_memory: bool) -> RealtimeState:
    """Ask for each of SCHED_FIFO at `priority` (1-99), pinning to `cpu`, and mlockall; report each answer.

    (The log writer is a process of its own: :func:`twiplab.session.place_log_writer` places it.)
    """
    state = RealtimeState()
    if priority is not None:
        what = f"SCHED_FIFO priority {priority}"
        if not hasattr(os, "sched_setscheduler"):
            state.grants.append(Grant(what, False, "not supported on this platform"))
        else:
            before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError as exc:
                state.grants.append(Grant(what, False, _why_no_rtprio(priority, exc.errno or 0)))
            else:
                state._policy = before
                state.grants.append(Grant(what, True))
    if cpu is not None:
        what = f"CPU affinity {{{cpu}}}"
        if not hasattr(os, "sched_setaffinity"):
            state.grants.append(Grant(what, False, "not supported on this platform"))
        else:
            before_cpus = os.sched_getaffinity(0)
            try:
                os.sched_setaffinity(0, {cpu})
            except OSError as exc:
                available = ",".join(str(c) for c in sorted(before_cpus))
                state.grants.append(
                    Grant(what, False, f"{os.strerror(exc.errno or 0)}; CPUs here: {available}")
                )
            else:
                state._affinity = before_cpus
                state.grants.append(Grant(what, True))
    if lock_memory:
        what = "mlockall (current and future pages)"
        try:
            libc = _libc()
            result = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE)
        except (OSError, AttributeError) as exc:
            state.grants.append(Grant(what, False, f"not supported on this platform ({exc})"))
        else:
            if result == 0:
                state._locked = True
                state.grants.append(Grant(what, True))
            else:
                state.grants.append(Grant(what, False, _why_no_mlock(ctypes.get_errno())))
    return state
