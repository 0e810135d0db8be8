"""A ROS domain for a run of its own: graphs, benchmarks and tests that start nodes pick a domain on
which nobody is, so that they neither take foreign messages nor inject theirs into a flight (a
benchmark's MAVLink node once published "disarmed" into a simulated flight on the same domain).

Two guards: a reservation (an exclusive lock on ``$TMPDIR/safemav-ros-domains/<id>.lock``, held for
the life of the process that took it, released by the OS however it ends) that every safemav run,
benchmark and test takes, and, for runs and benchmarks, a listen on the domain for participants of
anything else (3.5 s)."""
from __future__ import annotations

import fcntl
import os
import random
import tempfile
import time

_held: dict[int, int] = {}          # domain id -> lock file descriptor (this process)


def _lock_dir() -> str:
    d = os.path.join(tempfile.gettempdir(), "safemav-ros-domains")
    os.makedirs(d, exist_ok=True)
    return d


def reserve(domain: int) -> bool:
    """Take domain ``domain`` for this process; False if another safemav process holds it."""
    if domain in _held:
        return True
    try:
        path = os.path.join(_lock_dir(), f"{int(domain)}.lock")
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except PermissionError:             # another user's lock file: a read-only descriptor locks too
            fd = os.open(path, os.O_RDONLY)
    except OSError:                         # no shared lock directory here: nothing to coordinate with
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _held[domain] = fd
    return True


def release(domain: int) -> None:
    fd = _held.pop(domain, None)
    if fd is not None:
        os.close(fd)        # closing the descriptor releases the lock


def reserved_domain(candidates) -> int:
    """The first of ``candidates`` no other safemav process holds, reserved (no listening: for tests,
    which need a domain per test quickly). Raises RuntimeError if all are held."""
    for d in candidates:
        if reserve(d):
            return d
    raise RuntimeError("every candidate ROS domain is held by another safemav process")


def free_domain(tries: int = 8, listen_s: float = 3.5, candidates=None) -> int:
    """A ROS domain id (1..100) on which no other participant is heard now.

    Runs pick their domain at random; a run that shared one with a test or another run once took
    foreign odometry (and the AABM error went from 7 mm to 7 cm for 2 s).  DDS discovery on
    localhost takes 0.2 s, or 3.2 s when the first announcements cross (the next periodic one):
    hence ``listen_s``."""
    import rclpy
    pool = list(candidates) if candidates is not None else list(range(1, 101))
    tried = []
    for _ in range(min(tries, len(pool))):
        left = [x for x in pool if x not in tried and x not in _held]
        if not left:
            break
        d = random.choice(left)
        tried.append(d)
        if not reserve(d):              # another safemav run, benchmark or test is on it
            continue
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=d)
        try:
            node = rclpy.create_node("safemav_domain_probe", context=ctx)
            end = time.monotonic() + listen_s
            busy = False
            while time.monotonic() < end and not busy:
                time.sleep(0.05)
                busy = any(n != "safemav_domain_probe" for n in node.get_node_names())
            node.destroy_node()
        finally:
            ctx.try_shutdown()
        if not busy:
            return d                    # kept reserved for the life of this process
        release(d)
    for d in reversed(tried):           # nothing silent found: at least one no safemav process holds
        if reserve(d):
            return d
    return tried[-1] if tried else pool[0]
