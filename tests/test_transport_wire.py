"""The wire format: round trips are exact, and every kind of malformed message
is rejected with a ProtocolError that names what did not match."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from components.errors import ProtocolError
from orchestrator.transport import keys, wire

RUN = "run-a"


def _fields(n: int = 861) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    return {
        "w": rng.standard_normal(n),
        "dwdx": rng.standard_normal(n),
        "q": rng.standard_normal(15),
    }


def test_round_trip_is_bit_exact_and_zero_copy() -> None:
    f = _fields()
    f["w"][3] = -0.0
    f["dwdx"][5] = np.nextafter(0.0, 1.0)  # a subnormal
    msg = wire.encode(RUN, "fields", "structure", 12, 1.2e-4, fields=f, body={"x": [1, 2]})
    env = wire.decode(msg, run_id=RUN)
    assert (env.kind, env.sender, env.step, env.t, env.body) == (
        "fields",
        "structure",
        12,
        1.2e-4,
        {"x": [1, 2]},
    )
    for k, a in f.items():
        got = env.fields[k]
        assert got.dtype == np.dtype("<f8") and got.shape == a.shape
        assert got.tobytes() == a.tobytes()  # bit for bit, signed zero and subnormal included
        assert not got.flags.writeable  # a view on the received bytes, not a copy
    # the payload is the arrays plus a small header, nothing more
    assert len(msg) - sum(a.nbytes for a in f.values()) < 300


def test_arrays_inside_bodies_round_trip_as_writeable_copies() -> None:
    state = {"q": np.arange(3.0), "n": np.int64(4), "nested": {"i": np.arange(4), "s": "ok"}}
    env = wire.decode(wire.encode(RUN, "reply", "structure", -1, 0.0, body=state), run_id=RUN)
    assert np.array_equal(env.body["q"], state["q"]) and env.body["q"].flags.writeable
    assert env.body["nested"]["i"].dtype == np.dtype("<i8") and env.body["n"] == 4


def test_big_endian_input_goes_out_little_endian() -> None:
    a = np.arange(5.0).astype(">f8")
    env = wire.decode(wire.encode(RUN, "fields", "s", 0, 0.0, fields={"w": a}), run_id=RUN)
    assert env.fields["w"].dtype.str == "<f8" and np.array_equal(env.fields["w"], a)


def test_unsupported_values_are_refused_at_encoding() -> None:
    with pytest.raises(ProtocolError, match="complex128"):
        wire.encode(RUN, "fields", "s", 0, 0.0, fields={"w": np.zeros(3, complex)})
    with pytest.raises(ProtocolError, match="object"):
        wire.encode(RUN, "reply", "s", 0, 0.0, body={"o": object()})


def test_truncated_message_is_rejected() -> None:
    msg = wire.encode(RUN, "fields", "structure", 0, 0.0, fields=_fields())
    for cut in (1, len(msg) // 2, len(msg) - 1):
        with pytest.raises(ProtocolError, match="not valid msgpack"):
            wire.decode(msg[:cut], run_id=RUN)
    with pytest.raises(ProtocolError, match="not valid msgpack"):
        wire.decode(b"", run_id=RUN)


def _raw(**over: object) -> bytes:
    m = msgpack.unpackb(wire.encode(RUN, "fields", "structure", 3, 3e-5, fields=_fields()))
    m.update(over)
    return msgpack.packb(m, use_bin_type=True)


def test_wrong_schema_version_is_rejected() -> None:
    with pytest.raises(ProtocolError, match=r"schema version 3 != 1"):
        wire.decode(_raw(v=3), run_id=RUN)
    with pytest.raises(ProtocolError, match=r"schema version 1.0 != 1"):
        wire.decode(_raw(v=1.0), run_id=RUN)
    # version 2 is a grouped step message: its group is required
    with pytest.raises(ProtocolError, match=r"group None is not a non-negative integer"):
        wire.decode(_raw(v=2), run_id=RUN)
    with pytest.raises(ProtocolError, match=r"group -1 is not a non-negative integer"):
        wire.decode(_raw(v=2, group=-1), run_id=RUN)
    with pytest.raises(ProtocolError, match="schema version None"):
        m = msgpack.unpackb(_raw())
        del m["v"]
        wire.decode(msgpack.packb(m), run_id=RUN)


def test_wrong_run_id_is_rejected() -> None:
    with pytest.raises(ProtocolError, match=r"run id 'run-b' != 'run-a'"):
        wire.decode(_raw(run="run-b"), run_id=RUN)


def test_wrong_kind_step_and_header_types_are_rejected() -> None:
    with pytest.raises(ProtocolError, match="kind 'bogus'"):
        wire.decode(_raw(kind="bogus"), run_id=RUN)
    with pytest.raises(ProtocolError, match="kind 'fields' is not one of"):
        wire.decode(_raw(), run_id=RUN, kinds=("reply",))
    with pytest.raises(ProtocolError, match="step '3' is not an integer"):
        wire.decode(_raw(step="3"), run_id=RUN)
    with pytest.raises(ProtocolError, match="not a map"):
        wire.decode(msgpack.packb([1, 2]), run_id=RUN)
    env = wire.decode(_raw(), run_id=RUN)
    with pytest.raises(ProtocolError, match=r"step 3 from 'structure' != 4 \(expected\)"):
        wire.check_fields(env, {"w": (861,)}, step=4)


def test_wrong_shape_dtype_and_size_are_rejected() -> None:
    env = wire.decode(_raw(), run_id=RUN)
    with pytest.raises(ProtocolError, match=r"field 'w' .* shape \(861,\) != \(860,\)"):
        wire.check_fields(env, {"w": (860,)}, step=3)
    with pytest.raises(ProtocolError, match="field 'p' missing"):
        wire.check_fields(env, {"p": (861,)})
    f = msgpack.unpackb(_raw())["fields"]
    bad_dtype = {**f, "w": {**f["w"], "dtype": "<f4"}}
    with pytest.raises(ProtocolError, match=r"field 'w': dtype '<f4' is not one of"):
        wire.decode(_raw(fields=bad_dtype), run_id=RUN)
    bad_size = {**f, "w": {**f["w"], "shape": [862]}}
    with pytest.raises(ProtocolError, match=r"field 'w': 6888 bytes of data for shape \(862,\)"):
        wire.decode(_raw(fields=bad_size), run_id=RUN)
    i8 = wire.decode(
        wire.encode(RUN, "fields", "s", 3, 0.0, fields={"w": np.arange(861)}), run_id=RUN
    )
    with pytest.raises(ProtocolError, match="dtype <i8 != <f8"):
        wire.check_fields(i8, {"w": (861,)})


def test_extension_types_and_pickle_are_not_part_of_the_protocol() -> None:
    with pytest.raises(ProtocolError, match="extension type 42"):
        wire.decode(msgpack.packb({"v": 1, "x": msgpack.ExtType(42, b"\x80\x04")}), run_id=RUN)


def test_keys_are_namespaced_by_run_and_names_checked() -> None:
    assert keys.fields("r1", "structure") == "panelcosim/r1/fields/structure"
    assert keys.alive("r1", "fluid") != keys.alive("r2", "fluid")
    for bad in ("a/b", "*", "", "x" * 65, "a b", "$x"):
        with pytest.raises(Exception, match="transport.run_id"):
            keys.check_name("transport.run_id", bad)


def test_hot_path_encoder_and_reader_agree_with_the_general_codec() -> None:
    f = {k: v for k, v in _fields().items() if k != "q"}
    assert wire.encode_step(RUN, "structure", 5, 5e-5, f) == wire.encode(
        RUN, "fields", "structure", 5, 5e-5, fields=f
    )
    strided = {"w": np.arange(20.0)[::2]}  # not contiguous: the general encoder takes it
    assert wire.encode_step(RUN, "s", 0, 0.0, strided) == wire.encode(
        RUN, "fields", "s", 0, 0.0, fields=strided
    )
    reader = wire.StepReader(RUN, "structure", {"w": (861,), "dwdx": (861,)})
    msg = wire.encode_step(RUN, "structure", 5, 5e-5, f)
    got = reader.read(msg, 5)
    assert got is not None and got["w"].tobytes() == f["w"].tobytes()
    # anything but exactly the expected message goes to the slow path (None)
    others = [
        msg[:-3],
        wire.encode_step("other", "structure", 5, 5e-5, f),
        wire.encode_step(RUN, "fluid", 5, 5e-5, f),
        wire.encode_step(RUN, "structure", 6, 5e-5, f),
        wire.encode_step(RUN, "structure", 5, 5e-5, {**f, "w": f["w"][:-1]}),
        wire.encode_step(RUN, "structure", 5, 5e-5, {"w": f["w"]}),
        wire.encode(RUN, "fault", "structure", 5, 0.0, body="gone"),
        _raw(v=2),
    ]
    for payload in others:
        assert reader.read(payload, 5) is None


def test_fixed_layout_writer_decodes_like_the_general_codec_and_reader_checks_it() -> None:
    f = {k: v for k, v in _fields().items() if k != "q"}
    shapes = {k: v.shape for k, v in f.items()}
    writer = wire.StepWriter(RUN, "structure", shapes)
    for step in (0, 5, 300, 2**40):  # every msgpack int width of the general encoder
        msg = writer.write(step, step * 1e-5, f)
        fixed = wire.decode(msg, run_id=RUN, kinds=("fields",))
        general = wire.decode(
            wire.encode(RUN, "fields", "structure", step, step * 1e-5, f), run_id=RUN
        )
        assert (fixed.kind, fixed.sender, fixed.step, fixed.t, fixed.body) == (
            general.kind,
            general.sender,
            general.step,
            general.t,
            general.body,
        )
        assert {k: a.tobytes() for k, a in fixed.fields.items()} == {
            k: a.tobytes() for k, a in general.fields.items()
        }
    # other names, shapes or dtypes: the caller falls back to the general encoder
    assert writer.write(1, 0.0, {**f, "w": f["w"][:-1]}) is None
    assert writer.write(1, 0.0, {**f, "w": f["w"].astype(np.float32)}) is None
    assert writer.write(1, 0.0, {"w": f["w"]}) is None
    reader = wire.StepReader(RUN, "structure", shapes)
    msg = writer.write(7, 7e-5, f)
    got = reader.read(msg, 7)
    assert got is not None and {k: a.tobytes() for k, a in got.items()} == {
        k: a.tobytes() for k, a in f.items()
    }
    assert reader.read(msg, 8) is None  # another step
    flipped = bytearray(msg)
    flipped[msg.index(b"structure")] ^= 1  # another sender, same length
    assert reader.read(bytes(flipped), 7) is None
    assert reader.read(msg[:-1], 7) is None
    assert reader.read(wire.StepWriter("other", "structure", shapes).write(7, 0.0, f), 7) is None
    # the general layout is still read (a peer in another language need not match bytes)
    general = wire.encode(RUN, "fields", "structure", 7, 7e-5, fields=f)
    assert reader.read(general, 7) is not None


def test_a_put_bytearray_is_copied_so_the_writer_may_reuse_its_buffer() -> None:
    """The host puts StepWriter's buffer and overwrites it at the next step."""
    import zenoh

    from orchestrator.transport.session import (
        free_tcp_port,
        loopback_endpoint,
        open_session,
        peer_settings,
    )

    a, b = loopback_endpoint(free_tcp_port()), loopback_endpoint(free_tcp_port())
    s1, s2 = open_session(peer_settings([a], [])), open_session(peer_settings([b], [a]))
    try:
        sub = s2.declare_subscriber("test/bytearray")
        pub = s1.declare_publisher(
            "test/bytearray", congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        buf = bytearray(20865)
        for _ in range(200):  # until the subscription reached the publisher's session
            pub.put(buf)
            if sub.try_recv() is not None:
                break
            time.sleep(0.01)
        while sub.try_recv() is not None:
            pass
        for i in range(300):
            sent = bytes([1 + i % 250]) * len(buf)
            buf[:] = sent
            pub.put(buf)
            buf[:] = b"\xff" * len(buf)  # the next step's write, at once
            got = sub.recv().payload.to_bytes()
            while got[0] == 0:  # a late probe
                got = sub.recv().payload.to_bytes()
            assert got == sent
    finally:
        s1.close()
        s2.close()


def test_grouped_step_messages_carry_their_group_and_are_checked_by_it() -> None:
    f = {"p": np.random.default_rng(3).standard_normal((2, 861))}
    msg = bytes(wire.StepWriter(RUN, "fluid", {"p": (2, 861)}, group=1).write(7, 7e-5, f))
    env = wire.decode(msg, run_id=RUN)
    assert (env.step, env.group, env.t) == (7, 1, 7e-5)
    assert env.fields["p"].tobytes() == f["p"].tobytes()
    same = wire.decode(wire.encode(RUN, "fields", "fluid", 7, 7e-5, fields=f, group=1), run_id=RUN)
    assert (same.step, same.group) == (7, 1)
    assert (
        wire.decode(wire.encode(RUN, "fields", "fluid", 7, 7e-5, fields=f), run_id=RUN).group == 0
    )
    # the fast reader takes only its own group (fixed layout and parsed alike)
    own = wire.StepReader(RUN, "fluid", {"p": (2, 861)}, group=1)
    other = wire.StepReader(RUN, "fluid", {"p": (2, 861)}, group=0)
    ungrouped = wire.StepReader(RUN, "fluid", {"p": (2, 861)})
    reordered = msgpack.packb(dict(reversed(msgpack.unpackb(msg).items())), use_bin_type=True)
    for m in (msg, reordered):
        assert own.read(m, 7)["p"].tobytes() == f["p"].tobytes()
        assert own.read(m, 8) is None
        assert other.read(m, 7) is None and ungrouped.read(m, 7) is None
    # and the slow path names the mismatch
    with pytest.raises(ProtocolError, match=r"group 1 from 'fluid' at step 7 != 0 \(expected\)"):
        wire.check_fields(env, {"p": (2, 861)}, step=7, group=0)
    with pytest.raises(ProtocolError, match=r"'p' from 'fluid' at step 7 group 1: shape"):
        wire.check_fields(env, {"p": (3, 861)}, step=7, group=1)
    wire.check_fields(env, {"p": (2, 861)}, step=7, group=1)


@pytest.mark.parametrize("group", [None, 0, 300])
def test_fixed_layout_aligns_every_array_and_stays_plain_msgpack(group) -> None:
    """Every array's data starts 8-byte aligned in the message (padding as
    wider string headers), for empty, small (bin8), mid (bin16) and large
    (bin32) arrays, 1-D and 2-D: any msgpack reader decodes it to the same
    arrays, and the fast reader hands out aligned views."""
    shapes = {"a": (0,), "b": (3,), "c": (2, 0), "d": (100, 50), "e": (9000,), "f": (2, 5)}
    writer = wire.StepWriter("run1", "structure", shapes, group)
    rng = np.random.default_rng(3)
    fields = {n: rng.standard_normal(s) for n, s in shapes.items()}
    msg = bytes(writer.write(4, 0.25, fields))
    assert all(offset % 8 == 0 for _, offset, _, _ in writer.layout.arrays)
    plain = msgpack.unpackb(msg, raw=False)
    for n, s in shapes.items():
        a = plain["fields"][n]
        assert a["dtype"] == "<f8" and a["shape"] == list(s)
        assert np.frombuffer(a["data"], "<f8").reshape(s).tobytes() == fields[n].tobytes()
    env = wire.decode(msg, run_id="run1")
    got = wire.StepReader("run1", "structure", shapes, group).read(msg, 4)
    for n in shapes:
        assert env.fields[n].tobytes() == fields[n].tobytes() == got[n].tobytes()
        assert got[n].flags.aligned
