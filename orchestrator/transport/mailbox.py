"""Step mailboxes: the step messages of components on one host, through shared memory.

Zenoh carries every message of a run. On one host, though, each step message
costs the sender and the receiver a wake-up of zenoh's threads and a trip
through the loopback TCP stack, about 100 us of CPU on this class of machine
whatever the message's size: for an ensemble stepped in groups, that is more
than the steps themselves. A *mailbox* takes the step data off that path:

* a file in shared memory (``/dev/shm``) per sender and group, created by the
  sender (mode 0600, named after the run id and the orchestrator's token for
  the run, so another run, even one given the same run id, or another user
  cannot reach it; a reader takes only such a file), holding the sender's
  latest step message: the same bytes as on
  zenoh, checked by the receiver the same way;
* a seqlock over it (``csrc/mailbox.c``): the sender makes the sequence number
  odd, writes the message and makes it even; the receiver copies the message
  and keeps the copy only if the number was even and unchanged;
* the receiver polls the sequence number while it waits (for the case's
  ``[transport] poll_us``, as it polls zenoh), then sets a *sleeping* flag in
  the mailbox and blocks on its zenoh subscriber. A sender that sees the flag
  after writing rings a *doorbell*: a ``mailbox`` message on its zenoh fields
  key. The first message in a new mailbox always rings it.

Control calls, liveliness, faults and records stay on zenoh: a dead or hung
peer is detected as before, and a fault wake-up reaches a polling receiver
through its zenoh subscriber. The data dependency of the loose scheme (one
message per sender and group, answered before the next) means a mailbox
never holds two unread messages; the seqlock makes a late reader skip a
message being overwritten rather than read it torn.

The orchestrator turns mailboxes on per schedule (``Schedule.mailbox``: a
random token of the run's, part of the file names, so that two runs given the
same run id never share one) for components it spawned on its own host, and
removes a run's mailbox files when it closes the run (:func:`remove_run`),
also those of a process that was killed.
"""

from __future__ import annotations

import ctypes
import logging
import mmap
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Any

from components.errors import ProtocolError

log = logging.getLogger(__name__)

HEADER_BYTES = 64
"""The header before the message: magic, sequence number, sleeping flag, size (int64)."""
MAGIC = int.from_bytes(b"PCMBOX01", "little")
_SEQ, _SLEEPING, _SIZE = 8, 16, 24  # byte offsets of the header's fields
_CSRC = Path(__file__).with_name("csrc") / "mailbox.c"
_LIB: ctypes.CDLL | None = None
_LIB_ERROR: str | None = None


def _library() -> ctypes.CDLL | None:
    """The compiled ordering functions, or None (no compiler: mailboxes unavailable)."""
    global _LIB, _LIB_ERROR
    if _LIB is None and _LIB_ERROR is None:
        from components.structure.kernel import CompilerError, compiled_library

        try:
            lib = ctypes.CDLL(str(compiled_library("mailbox", [_CSRC])))
        except (CompilerError, OSError) as exc:
            _LIB_ERROR = str(exc)
            log.info("step mailboxes unavailable: %s", exc)
            return None
        i64, vp = ctypes.c_int64, ctypes.c_void_p
        for name, args, res in (
            ("mb_write_begin", [vp], i64),
            ("mb_write_end", [vp, vp], i64),
            ("mb_write_abort", [vp], None),
            ("mb_read_begin", [vp], i64),
            ("mb_read_end", [vp], i64),
            ("mb_sleep", [vp, vp], i64),
            ("mb_wake", [vp], None),
        ):
            f = getattr(lib, name)
            f.argtypes, f.restype = args, res
        _LIB = lib
    return _LIB


def directory() -> Path | None:
    """Where mailboxes live: ``/dev/shm`` (memory, never written to disk), or None."""
    d = Path("/dev/shm")
    return d if d.is_dir() and os.access(d, os.W_OK | os.X_OK) else None


def available() -> bool:
    """Whether this host can run mailboxes (a shared-memory directory and a C compiler)."""
    return directory() is not None and _library() is not None


def mailbox_path(run_id: str, sender: str, group: int | None = None, *, token: str = "") -> Path:
    """The mailbox file of ``sender``'s step messages (of ``group``) in run ``run_id``.

    ``token``: the orchestrator's random name for this run's mailboxes
    (``Schedule.mailbox``), so two runs given the same run id never share a
    file. The names are checked by the callers (:mod:`orchestrator.transport.keys`:
    letters, digits, ``_``, ``-`` and ``.``; the token: hex digits).
    """
    d = directory()
    if d is None:
        raise ProtocolError("no shared-memory directory (/dev/shm) for step mailboxes")
    mid = f"-{token}" if token else ""
    tail = "" if group is None else f"-g{int(group)}"
    return d / f"panel-cosim-{run_id}{mid}-{sender}{tail}"


def remove_run(
    run_id: str, senders: tuple[str, ...] = ("structure", "fluid"), *, token: str = ""
) -> int:
    """Unlink every mailbox file of ``senders`` in run ``run_id`` with ``token``
    (:func:`mailbox_path`), and their half-made temporary files; returns how
    many there were. Only this run's: not those of a run whose id extends this
    one (``<run_id>-2``), nor those of another token."""
    d = directory()
    if d is None:
        return 0
    names = "|".join(re.escape(x) for x in senders)
    mid = f"-{re.escape(token)}" if token else ""
    # a temporary name adds "." and mkstemp's letters, digits and "_" (never "-")
    mine = re.compile(
        rf"panel-cosim-{re.escape(run_id)}{mid}-(?:{names})(?:-g\d+)?(?:\.[A-Za-z0-9_]+)?"
    )
    count = 0
    for p in d.glob(f"panel-cosim-{run_id}-*"):
        if not mine.fullmatch(p.name):
            continue
        try:
            p.unlink()
            count += 1
        except OSError:
            pass
    return count


class _Mapped:
    """A mapped mailbox file: the header's addresses and the message's bytes."""

    def __init__(self, fd: int, size: int) -> None:
        self.mm = mmap.mmap(fd, HEADER_BYTES + size)
        self.size = size
        # one exported pointer kept for the mapping's life (released in close)
        self._anchor = ctypes.c_char.from_buffer(self.mm)
        base = ctypes.addressof(self._anchor)
        self.seq, self.sleeping = base + _SEQ, base + _SLEEPING
        self.body = memoryview(self.mm)[HEADER_BYTES:]

    def header(self, offset: int) -> int:
        return int.from_bytes(self.mm[offset : offset + 8], "little", signed=True)

    def close(self) -> None:
        self.body.release()
        del self._anchor
        self.mm.close()


class MailboxWriter:
    """The sender's side of one mailbox: creates the file, writes step messages.

    Parameters
    ----------
    path : Path
        The file (:func:`mailbox_path`); replaced if it exists.
    size : int
        Length of every message, in bytes (a :class:`~orchestrator.transport.wire.StepWriter`'s
        ``size``).
    """

    def __init__(self, path: Path, size: int) -> None:
        lib = _library()
        if lib is None:
            raise ProtocolError(f"step mailboxes unavailable: {_LIB_ERROR}")
        self._lib = lib
        self.path = Path(path)
        self.size = int(size)
        # written whole under a temporary name, then renamed: a receiver never
        # opens a file without its header
        fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", dir=self.path.parent)
        try:
            os.ftruncate(fd, HEADER_BYTES + self.size)
            self._map = _Mapped(fd, self.size)
        except BaseException:
            os.close(fd)
            os.unlink(tmp)
            raise
        os.close(fd)
        self._map.mm[_SIZE : _SIZE + 8] = self.size.to_bytes(8, "little")
        self._map.mm[0:8] = MAGIC.to_bytes(8, "little")
        try:
            os.replace(tmp, self.path)
        except OSError as exc:  # e.g. another user's file there (sticky /dev/shm)
            self._map.close()
            os.unlink(tmp)
            raise ProtocolError(f"cannot create the mailbox {self.path}: {exc}") from None
        self._fresh = True

    def write(self, writer: Any, step: int, t: float, fields: Any) -> bool | None:
        """Write ``writer``'s message of ``step`` at time ``t`` (s) with ``fields``.

        Returns
        -------
        bool or None
            Whether the sender must ring the doorbell (the receiver sleeps, or
            this is the mailbox's first message); None, with no new message,
            when ``fields`` do not fit ``writer`` or ``writer`` another size.
        """
        if writer.size != self.size:
            return None
        m, lib = self._map, self._lib
        lib.mb_write_begin(m.seq)
        if not writer.write_to(m.body, step, t, fields):
            lib.mb_write_abort(m.seq)
            return None
        sleeping = lib.mb_write_end(m.seq, m.sleeping)
        fresh, self._fresh = self._fresh, False
        return bool(sleeping) or fresh

    def close(self) -> None:
        """Unmap and remove the file."""
        self._map.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


class MailboxReader:
    """The receiver's side of one mailbox: takes each new message once.

    Use :meth:`open`, which returns None while the sender has not created it.
    """

    def __init__(self, path: Path, fd: int) -> None:
        lib = _library()
        if lib is None:
            raise ProtocolError(f"step mailboxes unavailable: {_LIB_ERROR}")
        self._lib = lib
        self.path = path
        st = os.fstat(fd)
        # only a file this user made for this user alone (the sender's): a
        # planted one (another owner, other permissions) never feeds a run
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise ProtocolError(
                f"mailbox {path}: refused (owner uid {st.st_uid}, mode "
                f"{stat.S_IMODE(st.st_mode):04o}; a mailbox is a regular file of this "
                "user with mode 0600)"
            )
        self._id = (st.st_dev, st.st_ino)
        if st.st_size < HEADER_BYTES:
            raise ProtocolError(f"mailbox {path}: {st.st_size} bytes, shorter than its header")
        self._map = _Mapped(fd, st.st_size - HEADER_BYTES)
        magic, size = self._map.header(0), self._map.header(_SIZE)
        if magic != MAGIC or size != self._map.size:
            self._map.close()
            raise ProtocolError(
                f"mailbox {path}: not a step mailbox (magic {magic:#x}, size {size} of "
                f"{st.st_size - HEADER_BYTES})"
            )
        self.seen = 0  # the sequence number of the last message taken

    @classmethod
    def open(cls, path: Path) -> MailboxReader | None:
        """The mailbox at ``path``, or None if it does not exist (yet)."""
        try:  # the sleeping flag is written; a symbolic link is refused
            fd = os.open(path, os.O_RDWR | getattr(os, "O_NOFOLLOW", 0))
        except FileNotFoundError:
            return None
        except OSError as exc:  # ELOOP: a link
            raise ProtocolError(f"mailbox {path}: cannot open it: {exc}") from None
        try:
            return cls(Path(path), fd)
        finally:
            os.close(fd)

    def take(self) -> bytes | None:
        """The next message (a copy of its bytes), or None if there is none yet."""
        m, lib = self._map, self._lib
        s = lib.mb_read_begin(m.seq)
        if s == self.seen or s & 1:
            return None
        msg = m.mm[HEADER_BYTES : HEADER_BYTES + m.size]
        if lib.mb_read_end(m.seq) != s:
            return None  # overwritten while copied: the next message is on its way
        self.seen = s
        return msg

    def sleep(self) -> bool:
        """Flag the receiver as sleeping; True if a message came in meanwhile
        (then :meth:`wake` and :meth:`take` it instead of blocking)."""
        s = self._lib.mb_sleep(self._map.sleeping, self._map.seq)
        return s != self.seen and not s & 1

    def wake(self) -> None:
        """Clear the sleeping flag."""
        self._lib.mb_wake(self._map.sleeping)

    def replaced(self) -> bool:
        """Whether the sender has removed this mailbox or made a new one at its path
        (its messages changed size): then close this reader and open the path again."""
        try:
            st = os.stat(self.path, follow_symlinks=False)
        except FileNotFoundError:
            return True
        return (st.st_dev, st.st_ino) != self._id

    def close(self) -> None:
        self._map.close()
