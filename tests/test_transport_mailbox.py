"""Same-host step mailboxes (``orchestrator.transport.mailbox``).

A mailbox holds the bytes of the zenoh step message and hands each message to
the reader once; unfit fields write nothing; a file that is not a mailbox is
refused; the sleeping flag decides the doorbell (the first message always
rings); a reader racing a writer in another process never takes a torn
message; files are private to the user and removed with their run. End to end,
ensembles whose step messages go through mailboxes (with and without groups)
equal their single in-process runs bit for bit, a killed fluid still stops
such a run naming it, and no mailbox file outlives its run. The case key
``[transport] mailbox`` is checked and resolved."""

from __future__ import annotations

import mmap
import os
import re
import signal
import stat
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from components.errors import ComponentDiedError, ProtocolError, SetupError
from orchestrator.case import parse_case
from orchestrator.recorder import read_results
from orchestrator.transport import mailbox, wire
from orchestrator.transport.host import FOLLOWER, SHM_MIN_BYTES, Schedule
from orchestrator.transport.mailbox import MailboxReader, MailboxWriter, mailbox_path
from tests.transport_procs import (
    ENSEMBLE_STEPS,
    LOADS,
    ensemble_case,
    in_thread,
    kill_children,
    serve_children,
    signal_and_wait,
)

pytestmark = pytest.mark.skipif(
    not mailbox.available(), reason="no /dev/shm or no C compiler for the mailboxes"
)

N = 861
SHAPES = {"w": (N,), "dwdx": (N,), "dwdt": (N,)}


@pytest.fixture
def run_id():
    """A fresh run id; its mailbox files are removed afterwards."""
    rid = f"mbtest-{uuid.uuid4().hex[:16]}"
    yield rid
    for p in Path("/dev/shm").glob(f"panel-cosim-{rid}-*"):
        p.unlink(missing_ok=True)


def _untokened(run_id: str, names) -> set[str]:
    """The file names of a run without the orchestrator's mailbox token (which
    each must have: eight hex digits after the run id)."""
    out = set()
    for name in names:
        m = re.fullmatch(rf"panel-cosim-{re.escape(run_id)}-[0-9a-f]{{8}}-(.+)", name)
        assert m, f"{name}: no mailbox token"
        out.add(f"panel-cosim-{run_id}-{m.group(1)}")
    return out


def _filled(step: int, shapes=SHAPES) -> dict[str, np.ndarray]:
    return {n: np.full(s, float(step)) for n, s in shapes.items()}


def _pair(run_id: str, group: int | None = None, shapes=SHAPES):
    sw = wire.StepWriter(run_id, "structure", shapes, group)
    path = mailbox_path(run_id, "structure", group)
    w = MailboxWriter(path, sw.size)
    r = MailboxReader.open(path)
    assert r is not None
    return sw, w, r


def _step(msg: bytes | None, run_id: str) -> int | None:
    """The step of a taken message (None: nothing taken)."""
    return None if msg is None else wire.decode(msg, run_id=run_id, kinds=("fields",)).step


def _seq(path: Path) -> int:
    return int.from_bytes(path.read_bytes()[8:16], "little", signed=True)


# -- unit: one mailbox --------------------------------------------------------------


@pytest.mark.parametrize("group", [None, 2])
def test_a_mailbox_message_is_the_zenoh_message_byte_for_byte(run_id, group) -> None:
    rng = np.random.default_rng(7)
    fields = {n: rng.standard_normal(s) for n, s in SHAPES.items()}
    sw, w, r = _pair(run_id, group)
    try:
        assert w.write(sw, 7, 7e-5, fields) is not None
        msg = r.take()
        expected = bytes(wire.StepWriter(run_id, "structure", SHAPES, group).write(7, 7e-5, fields))
        assert msg == expected
        got = wire.StepReader(run_id, "structure", SHAPES, group=group).read(msg, 7)
        assert got is not None and set(got) == set(fields)
        for n, a in fields.items():
            assert got[n].tobytes() == a.tobytes(), n
        env = wire.decode(msg, run_id=run_id, kinds=("fields",))
        assert (env.sender, env.step, env.t, env.group) == ("structure", 7, 7e-5, group or 0)
    finally:
        r.close()
        w.close()
    assert not w.path.exists()  # the writer removes its file


def test_take_returns_each_message_once_and_only_the_latest(run_id) -> None:
    sw, w, r = _pair(run_id)
    try:
        assert r.take() is None  # nothing written yet
        w.write(sw, 1, 1e-5, _filled(1))
        assert _step(r.take(), run_id) == 1
        assert r.take() is None
        w.write(sw, 2, 2e-5, _filled(2))
        w.write(sw, 3, 3e-5, _filled(3))
        assert _step(r.take(), run_id) == 3  # a mailbox holds the latest message
        assert r.take() is None
    finally:
        r.close()
        w.close()


def test_unfit_fields_write_no_message(run_id) -> None:
    sw, w, r = _pair(run_id)
    try:
        w.write(sw, 1, 1e-5, _filled(1))
        r.take()
        before = _seq(w.path)
        assert before > 0 and before % 2 == 0
        good = _filled(2)
        bad = [
            {**{k: v for k, v in good.items() if k != "w"}, "u": good["w"]},  # wrong name
            {**good, "w": np.zeros(N + 1)},  # wrong shape
            {**good, "w": np.zeros((1, N))},  # wrong rank
            {**good, "w": np.zeros(N, dtype=np.int64)},  # wrong dtype
            {**good, "extra": np.zeros(N)},  # one too many
            {k: v for k, v in good.items() if k != "w"},  # one missing
        ]
        for fields in bad:
            assert w.write(sw, 2, 2e-5, fields) is None, sorted(fields)
        other = wire.StepWriter(run_id, "structure", {"w": (N,)})  # another size
        assert w.write(other, 2, 2e-5, {"w": good["w"]}) is None
        assert _seq(w.path) == before  # rolled back: even, unchanged
        assert r.take() is None
        w.write(sw, 2, 2e-5, good)  # and the next good message goes through
        assert _step(r.take(), run_id) == 2
    finally:
        r.close()
        w.close()


def test_opening_a_missing_mailbox_gives_none(run_id, tmp_path) -> None:
    assert MailboxReader.open(mailbox_path(run_id, "fluid")) is None
    assert MailboxReader.open(tmp_path / "nothing") is None


def _fake(path: Path, magic: int, size_field: int, body: int) -> Path:
    path.write_bytes(
        magic.to_bytes(8, "little")
        + bytes(16)
        + size_field.to_bytes(8, "little")
        + bytes(mailbox.HEADER_BYTES - 32 + body)
    )
    os.chmod(path, 0o600)  # as a sender makes it (a reader refuses any other mode)
    return path


def test_a_file_that_is_not_a_mailbox_is_refused(tmp_path) -> None:
    ok = _fake(tmp_path / "ok", mailbox.MAGIC, 100, 100)
    MailboxReader.open(ok).close()  # the fakes below differ from a good one in one thing
    with pytest.raises(ProtocolError, match="not a step mailbox"):
        MailboxReader.open(_fake(tmp_path / "magic", mailbox.MAGIC ^ 1, 100, 100))
    with pytest.raises(ProtocolError, match="size 50 of 100"):
        MailboxReader.open(_fake(tmp_path / "size", mailbox.MAGIC, 50, 100))
    short = tmp_path / "short"
    short.write_bytes(bytes(10))
    os.chmod(short, 0o600)
    with pytest.raises(ProtocolError, match="shorter than its header"):
        MailboxReader.open(short)


def test_a_planted_file_or_link_is_refused(run_id, tmp_path) -> None:
    """A reader takes only a regular file of this user with mode 0600: not one
    another user (or a stray process) made readable to others, nor a link."""
    loose = _fake(tmp_path / "loose", mailbox.MAGIC, 100, 100)
    os.chmod(loose, 0o666)  # on top of _fake's 0600
    with pytest.raises(ProtocolError, match="refused .*mode 0666"):
        MailboxReader.open(loose)
    good = _fake(tmp_path / "good", mailbox.MAGIC, 100, 100)
    MailboxReader.open(good).close()
    link = tmp_path / "link"
    link.symlink_to(good)
    with pytest.raises(ProtocolError, match="cannot open"):
        MailboxReader.open(link)


def test_a_reader_sees_a_mailbox_made_again_at_its_path(run_id) -> None:
    """When the sender's messages change size it closes its mailbox and makes
    a new one at the same path: the old reader says so (``replaced``), and a
    reader opened again takes the new messages."""
    path = mailbox_path(run_id, "structure", 0)
    small = wire.StepWriter(run_id, "structure", {"dwdx": (5, 40)}, group=0)
    large = wire.StepWriter(run_id, "structure", {"dwdx": (6, 40)}, group=0)
    w = MailboxWriter(path, small.size)
    r = MailboxReader.open(path)
    try:
        assert w.write(small, 1, 0.0, {"dwdx": np.ones((5, 40))}) is True
        assert r.take() is not None and not r.replaced()
        w.close()
        assert r.replaced()  # removed
        w = MailboxWriter(path, large.size)
        assert w.write(large, 2, 0.0, {"dwdx": np.full((6, 40), 2.0)}) is True
        assert r.replaced() and r.take() is None  # the old mapping sees nothing new
        r.close()
        r = MailboxReader.open(path)
        got = wire.StepReader(run_id, "structure", {"dwdx": (6, 40)}, group=0).read(r.take(), 2)
        assert np.array_equal(got["dwdx"], np.full((6, 40), 2.0)) and not r.replaced()
    finally:
        r.close()
        w.close()


def test_a_reader_takes_nothing_while_the_sequence_number_is_odd(run_id) -> None:
    """Another writer of the protocol (its own mapping of the file): odd means
    being written, even and new means a message."""
    sw, w, r = _pair(run_id)
    try:
        w.write(sw, 1, 1e-5, _filled(1))
        r.take()
        with open(w.path, "r+b") as f, mmap.mmap(f.fileno(), 0) as mm:
            s = int.from_bytes(mm[8:16], "little")
            mm[8:16] = (s + 1).to_bytes(8, "little")
            assert r.take() is None
            assert r.sleep() is False  # a message being written is not pending
            r.wake()
            mm[8:16] = (s + 2).to_bytes(8, "little")
            assert _step(r.take(), run_id) == 1  # the same bytes, a new number
    finally:
        r.close()
        w.close()


def test_doorbell_rule_and_sleep(run_id) -> None:
    sw, w, r = _pair(run_id)
    try:
        assert w.write(sw, 1, 1e-5, _filled(1)) is True  # the first message always rings
        assert r.sleep() is True  # pending: take it instead of blocking
        r.wake()
        r.take()
        assert w.write(sw, 2, 2e-5, _filled(2)) is False  # reader awake: no doorbell
        r.take()
        assert r.sleep() is False  # nothing pending: block
        assert w.write(sw, 3, 3e-5, _filled(3)) is True  # reader sleeps: ring
        r.wake()
        assert _step(r.take(), run_id) == 3
        assert w.write(sw, 4, 4e-5, _filled(4)) is False  # awake again
        assert w.write(sw, 5, 5e-5, {"w": np.zeros(3)}) is None  # unfit: no ring either
    finally:
        r.close()
        w.close()
    # a new mailbox of the same sender rings its first message again
    w2 = MailboxWriter(mailbox_path(run_id, "structure"), sw.size)
    try:
        assert w2.write(sw, 6, 6e-5, _filled(6)) is True
        assert w2.write(sw, 7, 7e-5, _filled(7)) is False
    finally:
        w2.close()


def test_paths_name_the_run_sender_and_group(run_id) -> None:
    p = mailbox_path(run_id, "fluid", 3)
    assert p.parent == Path("/dev/shm") and p.name.startswith("panel-cosim-")
    assert run_id in p.name and "fluid" in p.name and p.name.endswith("g3")
    assert len({p, mailbox_path(run_id, "fluid", 0), mailbox_path(run_id, "fluid")}) == 3
    assert mailbox_path(run_id, "structure") != mailbox_path(run_id, "fluid")
    assert mailbox_path(run_id, "fluid", 3) != mailbox_path(run_id + "x", "fluid", 3)


def test_files_are_private_and_removed_per_run(run_id) -> None:
    other = f"{run_id}x"
    writers = [
        MailboxWriter(mailbox_path(run_id, "structure"), 100),
        MailboxWriter(mailbox_path(run_id, "fluid", 0), 100),
        MailboxWriter(mailbox_path(run_id, "fluid", 1), 100),
        MailboxWriter(mailbox_path(other, "fluid"), 100),
    ]
    try:
        for w in writers:
            st = w.path.stat()
            assert stat.S_IMODE(st.st_mode) == 0o600 and st.st_uid == os.getuid(), w.path
        # no temporary file is left beside them
        assert {p.name for p in Path("/dev/shm").glob(f"panel-cosim-{run_id}-*")} == {
            w.path.name for w in writers[:3]
        }
        assert mailbox.remove_run(run_id) == 3
        assert [w.path.exists() for w in writers] == [False, False, False, True]
        assert mailbox.remove_run(run_id) == 0
        assert mailbox.remove_run(other) == 1
    finally:
        for w in writers:
            w.close()  # the file may be gone already


def test_removing_a_run_leaves_a_run_whose_id_extends_it(run_id) -> None:
    w = MailboxWriter(mailbox_path(f"{run_id}-2", "fluid"), 100)
    # run ids may hold "." too: "<run>-structure.v2" is another run, not a temp name
    dotted = MailboxWriter(mailbox_path(f"{run_id}-structure.v2", "fluid", 3), 100)
    try:
        mailbox.remove_run(run_id)
        assert w.path.exists() and dotted.path.exists()
    finally:
        w.close()
        dotted.close()


def test_two_tokens_of_one_run_id_never_share_a_file(run_id) -> None:
    """Two runs given the same run id at once (their orchestrators' tokens
    differ) write and remove only their own mailboxes."""
    sw = wire.StepWriter(run_id, "structure", SHAPES)
    a = MailboxWriter(mailbox_path(run_id, "structure", token="0a0a0a0a"), sw.size)
    b = MailboxWriter(mailbox_path(run_id, "structure", token="0b0b0b0b"), sw.size)
    try:
        assert a.path != b.path and run_id in a.path.name and "0a0a0a0a" in a.path.name
        ra = MailboxReader.open(a.path)
        assert b.write(sw, 7, 0.0, _filled(7)) is True
        assert ra.take() is None  # B's message never reaches A's reader
        assert a.write(sw, 3, 0.0, _filled(3)) is True and _step(ra.take(), run_id) == 3
        ra.close()
        assert mailbox.remove_run(run_id, token="0b0b0b0b") == 1
        assert a.path.exists() and not b.path.exists()
    finally:
        a.close()
        b.close()
    from orchestrator.transport.distributed import Cluster

    case = parse_case(f"{SPAWN}[transport]\nrun_id = 'fixed'\n")
    one, two = Cluster(case), Cluster(case)  # the same case file run twice at once
    try:
        assert one.run_id == two.run_id == "fixed"
        assert re.fullmatch("[0-9a-f]{8}", one.mailbox_token)
        assert one.mailbox_token != two.mailbox_token
    finally:
        one.close()
        two.close()


WRITER = """
import os, sys, time
import numpy as np
from orchestrator.transport import mailbox, wire
run_id, n, seconds, stop = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
shapes = {"w": (n,), "dwdx": (n,), "dwdt": (n,)}
sw = wire.StepWriter(run_id, "structure", shapes)
box = mailbox.MailboxWriter(mailbox.mailbox_path(run_id, "structure"), sw.size)
fields = {k: np.empty(s) for k, s in shapes.items()}
k, end = 0, time.monotonic() + seconds
while time.monotonic() < end and not os.path.exists(stop):
    k += 1
    for a in fields.values():
        a.fill(float(k))
    box.write(sw, k, k * 1e-5, fields)
print(k, flush=True)
box.close()
"""


@pytest.mark.timeout(45)
def test_a_reader_racing_a_writer_process_never_takes_a_torn_message(run_id, tmp_path) -> None:
    """Messages of 2.4 MB written back to back by another process, until the
    reader has taken 30 of them and raced it for 1.5 s (12 s at most): every
    message taken decodes, has a later step than the one before, and every
    element of its arrays is its step."""
    n = 100_000
    root = Path(__file__).resolve().parents[1]
    stop = tmp_path / "stop"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, run_id, str(n), "12", str(stop)],
        cwd=root,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        path = mailbox_path(run_id, "structure")
        deadline = time.monotonic() + 20
        r = None
        while r is None and time.monotonic() < deadline and proc.poll() is None:
            r = MailboxReader.open(path)
            time.sleep(0.001)
        assert r is not None, "the writer never created its mailbox"
        steps: list[int] = []
        raced = time.monotonic()

        def check(msg: bytes) -> None:
            env = wire.decode(msg, run_id=run_id, kinds=("fields",))
            k = env.step
            assert env.t == k * 1e-5 and (not steps or k > steps[-1]), (k, steps[-1:])
            for name, a in env.fields.items():
                assert a.shape == (n,) and (a == float(k)).all(), (k, name)
            steps.append(k)

        while proc.poll() is None:
            msg = r.take()
            if msg is not None:
                check(msg)
                if len(steps) >= 30 and time.monotonic() - raced > 1.5:
                    stop.touch()  # raced enough (a loaded machine takes few)
        last = int(proc.communicate(timeout=10)[0])
        msg = r.take()  # the writer's last message (the file is unlinked, still mapped)
        if msg is not None:
            check(msg)
        r.close()
        assert proc.returncode == 0
        assert steps[-1] == last  # nothing lost at the end
        assert len(steps) >= 10, len(steps)  # the reader did race the writer
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


# -- the rule of use ----------------------------------------------------------------

SPAWN = '[components.structure]\nwhere = "spawn"\n[components.fluid]\nwhere = "spawn"\n'
REMOTE_FLUID = (
    '[components.structure]\nwhere = "spawn"\n'
    '[components.fluid]\nwhere = "remote"\nendpoints = ["tcp/127.0.0.1:7452"]\n'
)


def test_schedule_mailbox_goes_on_the_wire() -> None:
    s = Schedule(0, 10, 1e-5, FOLLOWER, {"p": (5, N)}, mailbox="0a1b2c3d")
    assert s.to_wire()["mailbox"] == "0a1b2c3d"
    assert Schedule.from_wire(s.to_wire()) == s
    old = {k: v for k, v in s.to_wire().items() if k != "mailbox"}
    assert Schedule.from_wire(old).mailbox == ""  # a schedule without the key: zenoh
    for bad in (True, "False", "../x", "0A1B"):  # only a token of hex digits names files
        with pytest.raises(ProtocolError, match="schedule mailbox"):
            Schedule.from_wire({**old, "mailbox": bad})


class _Handle:
    def __init__(self) -> None:
        self.schedules: list[dict] = []

    def run(self, schedule: dict) -> None:
        self.schedules.append(schedule)


@pytest.mark.parametrize(
    "transport, size, groups, expected",
    [
        ("", 1, (), False),  # a single run: 14 kB messages to the fluid
        ("", 3, (), False),  # 41 kB
        ("", 5, (), True),  # 69 kB
        ("", 5, (3, 2), False),  # 41 kB and 28 kB groups
        ("", 8, (4, 4), False),  # 55 kB groups
        ("", 10, (5, 5), True),  # 69 kB groups
        ("mailbox = true", 5, (), True),
        ("mailbox = true", 1, (), True),  # true: every step message, small ones too
        ("mailbox = false", 64, (), False),
    ],
)
def test_only_ensembles_step_messages_go_through_mailboxes(
    transport, size, groups, expected
) -> None:
    from orchestrator.transport.distributed import Cluster

    cluster = Cluster(parse_case(f"{SPAWN}[transport]\n{transport}\n"))
    try:
        handles = cluster.handles = {"structure": _Handle(), "fluid": _Handle()}
        b = () if size == 1 else (size,)
        # what piston theory reads (dwdx, dwdt) and what the structure reads
        shapes = {
            "fluid": {"dwdx": (*b, N), "dwdt": (*b, N)},
            "structure": {"p": (*b, N)},
        }
        big = 8 * 2 * N * size // max(1, len(groups)) >= SHM_MIN_BYTES
        assert expected == (transport == "mailbox = true" or (big and transport == ""))
        cluster.start_schedule(0, 10, 1e-5, shapes, groups=groups)
        for h in handles.values():
            (s,) = h.schedules
            token = Schedule.from_wire(s).mailbox
            assert bool(token) is expected and (not token or token == cluster.mailbox_token)
    finally:
        cluster.handles = {}
        cluster.close()


@pytest.mark.parametrize(
    "placement",
    [
        REMOTE_FLUID,
        '[components.structure]\nwhere = "spawn"\n[components.fluid]\nwhere = "local"\n',
        SPAWN.replace('"spawn"\n[', '"spawn"\nconnect = ["tcp/127.0.0.1:7453"]\n[', 1),
    ],
    ids=["remote", "local", "connect"],
)
def test_forced_mailbox_needs_every_component_spawned_here(placement) -> None:
    with pytest.raises(SetupError) as info:
        parse_case(f"{placement}[transport]\nrun_id = 'r'\nmailbox = true\n")
    assert info.value.field == "transport.mailbox", info.value
    assert "where = 'spawn'" in str(info.value)


def test_bad_mailbox_value_is_refused_naming_the_key() -> None:
    for value in ('"yes"', "1", '"true"'):
        with pytest.raises(SetupError) as info:
            parse_case(f"{SPAWN}[transport]\nmailbox = {value}\n")
        assert info.value.field.startswith("transport.mailbox"), info.value
        assert "auto" in str(info.value)


def test_mailbox_auto_resolves_per_placement() -> None:
    from orchestrator.transport.distributed import mailbox_for

    spawned = parse_case(SPAWN)
    assert spawned.transport.mailbox == "auto"
    assert mailbox_for(spawned) is True  # this host has them (the module's skip)
    assert mailbox_for(parse_case(f"{SPAWN}[transport]\nmailbox = false\n")) is False
    assert mailbox_for(parse_case(f"{SPAWN}[transport]\nmailbox = true\n")) is True
    remote = parse_case(f"{REMOTE_FLUID}[transport]\nrun_id = 'r'\n")
    assert mailbox_for(remote) is False


# -- end to end ---------------------------------------------------------------------

STEPS = ENSEMBLE_STEPS


def _case(tmp_path: Path, rom_file: Path, out: str, *, steps=STEPS, extra="", transport=""):
    extra = f"{extra}\n{SPAWN}[transport]\n{transport}\n"
    return ensemble_case(tmp_path, rom_file, out, steps=steps, extra=extra)


class _Watch:
    """The mailbox files of a run seen while it runs (and their modes)."""

    def __init__(self, run_id: str) -> None:
        self.pattern = f"panel-cosim-{run_id}-*"
        self.seen: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            for p in Path("/dev/shm").glob(self.pattern):
                try:
                    self.seen.setdefault(p.name, stat.S_IMODE(p.stat().st_mode))
                except FileNotFoundError:
                    pass
            time.sleep(0.005)

    def stop(self) -> dict[str, int]:
        self._stop.set()
        self._thread.join(5)
        return {n: m for n, m in self.seen.items() if "." not in n}  # not the temp names


def _left(run_id: str) -> list[Path]:
    return list(Path("/dev/shm").glob(f"panel-cosim-{run_id}-*"))


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "size, groups, setting",
    [(5, 1, "true"), (10, 2, '"auto"'), (5, 1, "false")],
    ids=["5-true", "10x2-auto", "5-false"],
)
def test_mailbox_ensembles_equal_their_single_runs(
    tmp_path, rom_file, load_singles, run_id, size, groups, setting
) -> None:
    from orchestrator.transport.ensemble import run_ensemble

    which = [b % len(LOADS) for b in range(size)]
    cases = [
        _case(tmp_path, rom_file, f"m{b}", extra=LOADS[i], transport=f"mailbox = {setting}")
        for b, i in enumerate(which)
    ]
    watch = _Watch(run_id)
    try:
        results = run_ensemble(cases, run_id=run_id, groups=groups)
    finally:
        seen = watch.stop()
    for b, (i, r) in enumerate(zip(which, results, strict=True)):
        assert r.status == "completed", b
        got, want = read_results(r.rundir), load_singles[i]
        assert got.rows == want.rows == STEPS + 1
        for name in ("time", "q", "qdot", "probe_w", "probe_dwdt"):
            x, y = getattr(want, name), getattr(got, name)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (b, name)
    if setting == "false":
        assert seen == {}
    else:
        tails = [""] if groups == 1 else [f"-g{g}" for g in range(groups)]
        assert _untokened(run_id, seen) == {
            f"panel-cosim-{run_id}-{c}{t}" for c in ("structure", "fluid") for t in tails
        }
        assert set(seen.values()) == {0o600}
    assert not _left(run_id)
    assert not serve_children()


@pytest.mark.timeout(90)
def test_killed_fluid_stops_a_mailbox_ensemble_naming_it(tmp_path, rom_file, run_id) -> None:
    from orchestrator.transport.ensemble import run_ensemble

    cases = [
        _case(tmp_path, rom_file, f"f{b}", steps=200_000, transport="mailbox = true")
        for b in range(5)
    ]
    thread, box = in_thread(lambda: run_ensemble(cases, run_id=run_id, groups=1))
    try:
        deadline = time.monotonic() + 60
        while len(_left(run_id)) < 2 and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.01)
        time.sleep(0.3)  # well into the steps
        assert thread.is_alive(), box
        assert _untokened(run_id, (p.name for p in _left(run_id))) == {
            f"panel-cosim-{run_id}-structure",
            f"panel-cosim-{run_id}-fluid",
        }
        err, took = signal_and_wait("fluid", signal.SIGKILL, thread, box)
        assert isinstance(err, ComponentDiedError), box
        assert err.component == "fluid" and "'fluid'" in str(err)
        assert took <= 5.0
        assert not _left(run_id), "the killed fluid's mailbox outlived the run"
        assert not serve_children(), "a component process was left behind"
    finally:
        kill_children(thread)


@pytest.mark.timeout(120)
def test_a_regrouped_ensemble_reopens_the_mailboxes_made_again(tmp_path, rom_file, run_id):
    """Re-grouping an ensemble between schedules changes the size of the group
    messages: each sender makes a new mailbox at the same path, and each
    receiver, which had mapped the old one, opens the new one (it used to wait
    on the removed file until the stall timeout). The run goes on and equals
    the same schedules with zenoh samples bit for bit."""
    from orchestrator.assembly import fluid_setup, make_rom, structure_setup
    from orchestrator.transport.distributed import Cluster, StreamingLooseScheme

    def schedules(setting: str) -> dict[str, np.ndarray]:
        cases = [
            _case(
                tmp_path,
                rom_file,
                f"{setting}{b}",
                steps=40,
                extra=LOADS[b % 3],
                transport=f"mailbox = {setting}",
            )
            for b in range(10)
        ]
        rom = make_rom(cases[0])
        with Cluster(cases[0], run_id=f"{run_id}{setting}") as cluster:
            s, f = cluster.handles["structure"], cluster.handles["fluid"]
            s.ensemble(10)
            f.ensemble(10)
            static = f.initialize({"members": [fluid_setup(c, rom.nodes) for c in cases]})
            one = [{k: v[b] for k, v in static.items()} for b in range(10)]
            kin0 = s.initialize(
                {"members": [structure_setup(c, one[b], rom.n_modes) for b, c in enumerate(cases)]}
            )
            dt = cases[0].time.dt
            first = StreamingLooseScheme(cluster, kin0, 10, 0, groups=(5, 5))
            for k in range(10):
                first.advance(k, k * dt, dt)
            # what a restore does: the states back, leftovers drained
            s.set_state(s.get_state(), s.outputs())
            f.set_state(f.get_state())
            second = StreamingLooseScheme(cluster, kin0, 20, 0, groups=(6, 4))
            t0 = time.monotonic()
            for k in range(10, 20):
                out = second.advance(k, k * dt, dt)
            assert time.monotonic() - t0 < 10.0
            return {n: np.array(v) for n, v in out.items()}

    with_boxes, without = schedules("true"), schedules("false")
    assert set(with_boxes) == set(without)
    for n in without:
        assert np.array_equal(with_boxes[n], without[n]), n
