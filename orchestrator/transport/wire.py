"""The wire format: one msgpack envelope per zenoh sample, no pickle.

Every message is a msgpack map (string keys) with a fixed header::

    {"v": 1, "run": "<run id>", "kind": "<kind>", "from": "<sender>",
     "step": <int>, "t": <float, s>, "fields": {...}, "body": <any>}

The step messages of a pipelined ensemble (the cases split into groups in
flight at once) are version 2: the same map with a ``"group": <int>`` entry
after ``step``. Receivers accept both versions.

``fields`` maps a field name to an array. Arrays, in ``fields`` and anywhere
inside ``body``, are maps with exactly the keys ``dtype`` (``"<f8"`` or
``"<i8"``), ``shape`` (list of int) and ``data`` (msgpack bin: the raw
little-endian bytes, C order). The full protocol is in ``docs/protocol.md``.

Copies are kept to the minimum msgpack allows: an outgoing array is handed to
msgpack as a buffer (one copy into the packed message), an incoming one is a
read-only ``np.frombuffer`` view on the bytes msgpack returns (no copy).
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from components.errors import ProtocolError

SCHEMA_VERSION = 1
"""Version of the envelope and of the message sequence in ``docs/protocol.md``."""
GROUPED_VERSION = 2
"""Version of a step message that carries a ``group`` (pipelined ensembles):
version 1 plus that entry. Only grouped step messages use it, so a run without
groups is version 1 throughout and a peer that knows only version 1 rejects a
grouped message by its version."""
VERSIONS = (SCHEMA_VERSION, GROUPED_VERSION)
"""The versions a receiver accepts."""

KINDS = ("fields", "request", "reply", "report", "fault", "mailbox")
"""``fields``: a component's step outputs; ``request``/``reply``: control calls;
``report``: a component telling the orchestrator it rejected a message;
``fault``: a session-local wake-up when a peer died (never sent remotely);
``mailbox``: the doorbell of a same-host step mailbox (a new step message is
in the sender's mailbox, see :mod:`orchestrator.transport.mailbox`)."""

DTYPES = {"<f8": np.dtype("<f8"), "<i8": np.dtype("<i8")}
"""The only array dtypes on the wire: little-endian float64 and int64."""

_ARRAY_KEYS = frozenset(("dtype", "shape", "data"))


@dataclass(slots=True)
class Envelope:
    """One decoded message.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    sender : str
        Name of the sending component or ``"orchestrator"``.
    step : int
        Step index the message belongs to (``fields``: the time level ``t_k``).
    t : float
        Simulated time of that step, in s.
    fields : dict of str to ndarray
        Arrays, read-only views on the received bytes.
    body : Any
        Kind-specific content (request arguments, reply value, report text).
    run_id : str
        Run the message belongs to.
    group : int
        Group of a pipelined ensemble the step data belongs to (version 2);
        0 for a version-1 message.
    """

    kind: str
    sender: str
    step: int
    t: float
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    body: Any = None
    run_id: str = ""
    group: int = 0


_F8, _I8 = DTYPES["<f8"], DTYPES["<i8"]
_LOCAL = threading.local()  # one reusable packer per thread (zenoh callbacks encode too)


def _packer() -> msgpack.Packer:
    p = getattr(_LOCAL, "packer", None)
    if p is None:
        p = _LOCAL.packer = msgpack.Packer(use_bin_type=True, autoreset=True)
    return p


def _pack_array(name: str, a: np.ndarray) -> dict[str, Any]:
    if a.dtype != _F8 or not a.flags.c_contiguous:  # the hot path skips both conversions
        if a.dtype.kind == "f":
            a = np.ascontiguousarray(a, dtype=_F8)
        elif a.dtype.kind in "iub":
            a = np.ascontiguousarray(a, dtype=_I8)
        else:
            raise ProtocolError(f"array {name!r}: dtype {a.dtype} cannot go on the wire")
    # a buffer over the array: msgpack copies it once into the packed bytes
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": memoryview(a).cast("B")}


def _pack_value(name: str, value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return _pack_array(name, value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _pack_value(f"{name}.{k}", v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_pack_value(f"{name}[{i}]", v) for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return value
    raise ProtocolError(f"value {name!r} of type {type(value).__name__} cannot go on the wire")


def encode(
    run_id: str,
    kind: str,
    sender: str,
    step: int,
    t: float,
    fields: Mapping[str, np.ndarray] | None = None,
    body: Any = None,
    group: int | None = None,
) -> bytes:
    """Pack one envelope.

    Parameters
    ----------
    run_id, kind, sender : str
        Header values (see :class:`Envelope`).
    step : int
        Step index.
    t : float
        Simulated time, in s.
    fields : mapping of str to ndarray, optional
        Arrays sent as raw little-endian bytes (float arrays as ``<f8``,
        integer and bool arrays as ``<i8``).
    body : Any
        msgpack-serializable content; numpy arrays inside are packed as arrays.
    group : int, optional
        Group of a pipelined ensemble: the message is then version 2 with a
        ``group`` entry (see :data:`GROUPED_VERSION`).

    Returns
    -------
    bytes
        The msgpack message.
    """
    if kind not in KINDS:
        raise ProtocolError(f"unknown message kind {kind!r}")
    packed_fields = {
        k: _pack_array(k, v if type(v) is np.ndarray else np.asarray(v))
        for k, v in (fields or {}).items()
    }
    return _packer().pack(
        _header(run_id, kind, sender, step, t, group)
        | {"fields": packed_fields, "body": None if body is None else _pack_value("body", body)}
    )


def _header(
    run_id: str, kind: str, sender: str, step: int, t: float, group: int | None
) -> dict[str, Any]:
    """The header entries, in the order of the protocol's table."""
    h: dict[str, Any] = {
        "v": SCHEMA_VERSION if group is None else GROUPED_VERSION,
        "run": run_id,
        "kind": kind,
        "from": sender,
        "step": int(step),
    }
    if group is not None:
        h["group"] = int(group)
    h["t"] = float(t)
    return h


def _unpack_array(name: str, m: Any, *, copy: bool) -> np.ndarray:
    try:
        if type(m) is not dict or len(m) != 3:
            raise KeyError
        code, shape, data = m["dtype"], m["shape"], m["data"]
    except KeyError:
        raise ProtocolError(
            f"field {name!r}: not an array map with keys dtype, shape, data"
        ) from None
    dtype = DTYPES.get(code) if type(code) is str else None
    if dtype is None:
        raise ProtocolError(f"field {name!r}: dtype {code!r} is not one of {sorted(DTYPES)}")
    if type(shape) is not list:
        raise ProtocolError(f"field {name!r}: shape {shape!r} is not a list of sizes")
    count = 1
    for size in shape:
        if type(size) is not int or size < 0:
            raise ProtocolError(f"field {name!r}: shape {shape!r} is not a list of sizes")
        count *= size
    if type(data) is not bytes:
        raise ProtocolError(f"field {name!r}: data is not msgpack bin")
    if len(data) != count * dtype.itemsize:
        raise ProtocolError(
            f"field {name!r}: {len(data)} bytes of data for shape {tuple(shape)} "
            f"and dtype {code} (expected {count * dtype.itemsize})"
        )
    a = np.frombuffer(data, dtype=dtype)
    if len(shape) != 1:
        a = a.reshape(shape)
    return a.copy() if copy else a


def _unpack_value(name: str, value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == _ARRAY_KEYS:
            # arrays in bodies become states the component may update in place
            return _unpack_array(name, value, copy=True)
        return {k: _unpack_value(f"{name}.{k}", v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unpack_value(f"{name}[{i}]", v) for i, v in enumerate(value)]
    return value


def _no_ext(code: int, data: bytes) -> Any:
    raise ProtocolError(f"msgpack extension type {code} is not part of the protocol")


def decode(
    payload: bytes | bytearray | memoryview,
    *,
    run_id: str,
    kinds: tuple[str, ...] = KINDS,
) -> Envelope:
    """Unpack and check one envelope.

    Parameters
    ----------
    payload : bytes-like
        The received message.
    run_id : str
        The receiver's run; a message of another run is rejected.
    kinds : tuple of str
        Kinds the receiver accepts here.

    Returns
    -------
    Envelope

    Raises
    ------
    ProtocolError
        Not msgpack (e.g. truncated), a missing or mistyped header entry, a wrong
        schema version, run id or kind, or a malformed array. The text names what
        did not match.
    """
    try:
        m = msgpack.unpackb(
            payload, raw=False, use_list=True, strict_map_key=True, ext_hook=_no_ext
        )
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise ProtocolError(f"message is not valid msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(m, dict):
        raise ProtocolError(f"message is a msgpack {type(m).__name__}, not a map")
    version = m.get("v")
    if version not in VERSIONS or type(version) is not int:
        raise ProtocolError(
            f"schema version {version!r} != {SCHEMA_VERSION} (expected; "
            f"{GROUPED_VERSION} for grouped step messages)"
        )
    if m.get("run") != run_id:
        raise ProtocolError(f"run id {m.get('run')!r} != {run_id!r} (expected)")
    kind = m.get("kind")
    if kind not in kinds:
        raise ProtocolError(f"message kind {kind!r} is not one of {list(kinds)}")
    sender, step, t = m.get("from"), m.get("step"), m.get("t")
    if not isinstance(sender, str):
        raise ProtocolError(f"sender {sender!r} is not a string")
    if not isinstance(step, int) or isinstance(step, bool):
        raise ProtocolError(f"step {step!r} is not an integer")
    if not isinstance(t, (float, int)) or isinstance(t, bool):
        raise ProtocolError(f"time {t!r} is not a number")
    group = 0
    if version == GROUPED_VERSION:
        group = m.get("group")
        if type(group) is not int or group < 0:
            raise ProtocolError(
                f"group {group!r} is not a non-negative integer (schema version {version})"
            )
    raw_fields = m.get("fields", {})
    if not isinstance(raw_fields, dict):
        raise ProtocolError("fields is not a map")
    fields = {k: _unpack_array(k, v, copy=False) for k, v in raw_fields.items()}
    return Envelope(
        kind=kind,
        sender=sender,
        step=step,
        t=float(t),
        fields=fields,
        body=None if (body := m.get("body")) is None else _unpack_value("body", body),
        run_id=run_id,
        group=group,
    )


def check_fields(
    env: Envelope,
    expected: Mapping[str, tuple[int, ...]],
    *,
    step: int | None = None,
    group: int | None = None,
) -> None:
    """Check an envelope's step, group and field names, shapes and dtypes.

    Parameters
    ----------
    env : Envelope
        A decoded ``fields`` message.
    expected : mapping of str to tuple of int
        The fields the receiver needs and their shapes (a sender may add more).
    step : int, optional
        The step index the receiver waits for.
    group : int, optional
        The group it waits for (0 in a schedule without groups).

    Raises
    ------
    ProtocolError
        Naming the wrong step or group, the missing field, or the field whose
        shape or dtype does not match.
    """
    at = f"step {env.step}" + (f" group {env.group}" if env.group or group else "")
    if step is not None and env.step != step:
        raise ProtocolError(f"step {env.step} from {env.sender!r} != {step} (expected)")
    if group is not None and env.group != group:
        raise ProtocolError(
            f"group {env.group} from {env.sender!r} at step {env.step} != {group} (expected)"
        )
    for name, shape in expected.items():
        a = env.fields.get(name)
        if a is None:
            raise ProtocolError(f"field {name!r} missing from {env.sender!r} at {at}")
        if a.shape != tuple(shape):
            raise ProtocolError(
                f"field {name!r} from {env.sender!r} at {at}: "
                f"shape {a.shape} != {tuple(shape)} (expected)"
            )
        if a.dtype != DTYPES["<f8"]:
            raise ProtocolError(
                f"field {name!r} from {env.sender!r} at {at}: dtype {a.dtype.str} != <f8 (expected)"
            )


def encode_step(
    run_id: str,
    sender: str,
    step: int,
    t: float,
    fields: Mapping[str, np.ndarray],
    group: int | None = None,
) -> bytes:
    """:func:`encode` of a ``fields`` message, the hot path of a schedule.

    The same bytes as ``encode(run_id, "fields", sender, step, t, fields, group=group)``,
    with less Python work when every array is already C-contiguous float64.
    """
    packed = {}
    for name, a in fields.items():
        if type(a) is not np.ndarray or a.dtype != _F8 or not a.flags.c_contiguous:
            return encode(run_id, "fields", sender, step, t, fields=fields, group=group)
        packed[name] = {"dtype": "<f8", "shape": list(a.shape), "data": memoryview(a).cast("B")}
    return _packer().pack(
        _header(run_id, "fields", sender, step, t, group) | {"fields": packed, "body": None}
    )


_STEP, _TIME = struct.Struct(">q"), struct.Struct(">d")  # big-endian int64, float64


def _bin_header(n: int) -> bytes:
    """msgpack's header of ``n`` bytes of bin data, in its shortest form (as
    ``Packer.pack(bytes)`` writes it)."""
    if n < 1 << 8:
        return b"\xc4" + n.to_bytes(1, "big")
    if n < 1 << 16:
        return b"\xc5" + n.to_bytes(2, "big")
    return b"\xc6" + n.to_bytes(4, "big")


def _str(text: str, extra: int) -> bytes:
    """msgpack of the short string ``text``, its header ``extra`` (0, 1, 2 or 4)
    bytes longer than the shortest (fixstr, str8, str16, str32)."""
    data = text.encode()
    n = len(data)
    head = {
        0: bytes([0xA0 | n]),
        1: b"\xd9" + n.to_bytes(1, "big"),
        2: b"\xda" + n.to_bytes(2, "big"),
        4: b"\xdb" + n.to_bytes(4, "big"),
    }[extra]
    return head + data


class _Layout:
    """The byte layout of a fixed-width ``fields`` message (see :class:`StepWriter`).

    The message is valid msgpack, a map with the keys of :func:`encode` in the
    same order; ``step`` is always an int64 (``0xd3``) and ``t`` a float64
    (``0xcb``), the fields are in name order, so every byte but the step, the
    time and the array data is known in advance (the ``group`` of a grouped
    message, version 2, is one of the constant bytes).

    Attributes
    ----------
    template : bytes
        The whole message with zero step, time and data.
    step_at, t_at : int
        Offsets of the 8 big-endian bytes of the step and of the time.
    arrays : list of (str, int, int, tuple of int)
        Per field: name, data offset, element count, shape.
    """

    def __init__(
        self,
        run_id: str,
        sender: str,
        shapes: Mapping[str, tuple[int, ...]],
        group: int | None = None,
    ) -> None:
        p = msgpack.Packer(use_bin_type=True, autoreset=True)
        out = bytearray(p.pack_map_header(8 if group is None else 9))
        for key, value in (
            ("v", SCHEMA_VERSION if group is None else GROUPED_VERSION),
            ("run", run_id),
            ("kind", "fields"),
            ("from", sender),
        ):
            out += p.pack(key) + p.pack(value)
        out += p.pack("step") + b"\xd3"
        self.step_at = len(out)
        out += bytes(8)
        if group is not None:
            out += p.pack("group") + p.pack(int(group))
        out += p.pack("t") + b"\xcb"
        self.t_at = len(out)
        out += bytes(8) + p.pack("fields") + p.pack_map_header(len(shapes))
        self.arrays: list[tuple[str, int, int, tuple[int, ...]]] = []
        for name in sorted(shapes):
            shape = tuple(int(x) for x in shapes[name])
            count = int(np.prod(shape, dtype=np.int64))
            head = p.pack(name) + p.pack_map_header(3)
            rest = p.pack(list(shape)) + p.pack("data") + _bin_header(count * 8)
            # the data 8-byte aligned in the message (so in a receiver's buffer,
            # which starts aligned): 0-7 bytes of padding as wider msgpack
            # string headers of "dtype", "<f8" and "shape" (str8/16/32 for
            # +1/+2/+4 bytes; any msgpack reader takes them)
            pad = -(len(out) + len(head) + 6 + 4 + 6 + len(rest)) % 8
            out += head + _str("dtype", pad & 1) + _str("<f8", pad & 2) + _str("shape", pad & 4)
            out += rest + bytes(count * 8)
            self.arrays.append((name, len(out) - count * 8, count, shape))
        out += p.pack("body") + p.pack(None)
        self.template = bytes(out)
        # the constant pieces between the variable ones, for the reader's check
        cuts = [(self.step_at, 8), (self.t_at, 8)] + [(o, n * 8) for _, o, n, _ in self.arrays]
        self.constant: list[tuple[int, bytes]] = []
        at = 0
        for off, size in cuts:
            self.constant.append((at, self.template[at:off]))
            at = off + size
        self.constant.append((at, self.template[at:]))


class StepWriter:
    """Hot-path encoder of one sender's ``fields`` messages with fixed names and shapes.

    The message is prepared once (:class:`_Layout`); each :meth:`write` fills
    in the step, the time and the array bytes (one copy of each array) and
    returns the writer's own buffer, valid until the next :meth:`write`: hand
    it to ``Publisher.put`` at once (zenoh copies a ``bytearray`` when it is
    put), or take ``bytes()`` of it. :meth:`write_to` writes the same bytes
    into a buffer of the caller's (a zenoh shared-memory buffer), not through
    the writer's own message buffer. It decodes with :func:`decode` to the same envelope as
    ``encode(run_id, "fields", sender, step, t, fields)``; only the msgpack
    width of ``step`` (always int64) and the order of the fields (by name) may
    differ, both free in the protocol.

    Parameters
    ----------
    run_id, sender : str
        Header values.
    shapes : mapping of str to tuple of int
        The fields (float64) and their shapes.
    group : int, optional
        The group of a pipelined ensemble whose messages this writes (version 2).

    Attributes
    ----------
    layout : _Layout
        The message's byte layout.
    size : int
        Length of every message of this writer, in bytes.
    """

    def __init__(
        self,
        run_id: str,
        sender: str,
        shapes: Mapping[str, tuple[int, ...]],
        group: int | None = None,
    ) -> None:
        self.layout = _Layout(run_id, sender, shapes, group)
        self.size = len(self.layout.template)
        self._buf = bytearray(self.layout.template)
        self._views = [
            (name, shape, np.frombuffer(self._buf, dtype=_F8, count=n, offset=o).reshape(shape))
            for name, o, n, shape in self.layout.arrays
        ]
        # write_to's pieces, the array bytes written once: the head (the
        # template up to the first array, step and time in it), then per array
        # its data and the constant bytes up to the next one (or the end)
        tmpl, arrays = self.layout.template, self.layout.arrays
        self._head = bytearray(tmpl[: arrays[0][1] if arrays else len(tmpl)])
        ends = [o for _, o, _, _ in arrays[1:]] + [len(tmpl)]
        self._slots = [
            (name, shape, o, o + n * 8, end, tmpl[o + n * 8 : end])
            for (name, o, n, shape), end in zip(arrays, ends, strict=True)
        ]
        self._stages: list[tuple[bytearray, np.ndarray]] | None = None

    def write(self, step: int, t: float, fields: Mapping[str, np.ndarray]) -> bytearray | None:
        """The message of ``step`` at time ``t`` (s), or None when ``fields`` does not
        have exactly the float64 arrays and shapes of this writer (use :func:`encode`)."""
        if len(fields) != len(self._views):
            return None
        for name, shape, view in self._views:
            a = fields.get(name)
            if type(a) is not np.ndarray or a.dtype != _F8 or a.shape != shape:
                return None
            view[...] = a
        _STEP.pack_into(self._buf, self.layout.step_at, step)
        _TIME.pack_into(self._buf, self.layout.t_at, t)
        return self._buf

    def write_to(self, buf: Any, step: int, t: float, fields: Mapping[str, np.ndarray]) -> bool:
        """Write the message of ``step`` at time ``t`` (s) into ``buf``.

        Parameters
        ----------
        buf : object with slice assignment
            A buffer of exactly :attr:`size` bytes, assigned slice by slice
            (``buf[a:b] = piece``, ``piece`` a ``bytes`` or a buffer): a
            ``bytearray`` or a zenoh ``ZShmMut``. Its bytes become those
            :meth:`write` returns; every byte is written.
        step : int
            Step index.
        t : float
            Simulated time, in s.
        fields : mapping of str to ndarray
            The arrays, as for :meth:`write`.

        Returns
        -------
        bool
            False, with nothing written, when ``fields`` does not have exactly
            the float64 arrays and shapes of this writer (use :func:`encode`).

        Notes
        -----
        The template up to the first array (with the step and the time) and
        the constant bytes after each array are written, not the whole
        template: that would write the array bytes twice. An array goes in from
        its own memory where ``buf`` takes a buffer (a ``bytearray`` does).
        ``ZShmMut`` of eclipse-zenoh 1.10 takes only ``bytes`` and
        ``bytearray``: an array then goes through a staging ``bytearray`` of
        the writer's, one array large and reused for every array (so it stays
        in cache, unlike a whole message). Like :meth:`write`, ``write_to``
        uses buffers of the writer's: not in two threads at once.
        """
        if len(fields) != len(self._slots):
            return False
        arrays = []
        for name, shape, *_ in self._slots:
            a = fields.get(name)
            if type(a) is not np.ndarray or a.dtype != _F8 or a.shape != shape:
                return False
            arrays.append(a)
        head = self._head
        _STEP.pack_into(head, self.layout.step_at, step)
        _TIME.pack_into(head, self.layout.t_at, t)
        buf[0 : len(head)] = head
        raw = type(buf) not in _BYTES_ONLY
        for i, ((_, _, lo, hi, end, tail), a) in enumerate(zip(self._slots, arrays, strict=True)):
            if lo != hi:
                if raw and a.flags.c_contiguous:
                    try:  # the array's own bytes, no copy on the way
                        buf[lo:hi] = memoryview(a).cast("B")
                        lo = hi
                    except TypeError:  # bytes and bytearray only
                        _BYTES_ONLY.add(type(buf))
                        raw = False
                if lo != hi:
                    stage, view = (self._stages or self._staging())[i]
                    view[...] = a  # C order
                    buf[lo:hi] = stage
            buf[hi:end] = tail
        return True

    def _staging(self) -> list[tuple[bytearray, np.ndarray]]:
        """Per array: a staging buffer of its size (one per size) and a view on it."""
        if self._stages is None:
            by_size: dict[int, bytearray] = {}
            self._stages = []
            for _, shape, lo, hi, _, _ in self._slots:
                stage = by_size.setdefault(hi - lo, bytearray(hi - lo))
                self._stages.append((stage, np.frombuffer(stage, dtype=_F8).reshape(shape)))
        return self._stages


_BYTES_ONLY: set[type] = set()
"""Buffer types whose slice assignment refuses a memoryview (learnt on first use)."""


class StepReader:
    """Fast reader of the one message a schedule waits for.

    :meth:`read` returns the arrays of the ``fields`` message of ``sender`` at
    ``step`` with exactly the expected names, shapes and dtype, or None for
    anything else; the caller then runs :func:`decode` and :func:`check_fields`
    on it, which accept it the slow way or raise the precise error. A message
    laid out as :class:`StepWriter` writes it is checked by comparing its
    constant bytes, without parsing; any other valid layout is parsed.

    Parameters
    ----------
    run_id, sender : str
        Expected run and sender.
    shapes : mapping of str to tuple of int
        Expected fields (float64) and their shapes.
    group : int, optional
        Expected group of a pipelined ensemble (version-2 messages only).
    """

    def __init__(
        self,
        run_id: str,
        sender: str,
        shapes: Mapping[str, tuple[int, ...]],
        group: int | None = None,
    ) -> None:
        self.run_id = run_id
        self.sender = sender
        self.group = group
        self._version = SCHEMA_VERSION if group is None else GROUPED_VERSION
        self._layout = _Layout(run_id, sender, shapes, group)
        self._size = len(self._layout.template)
        self._at = [at for at, _ in self._layout.constant]
        self._pieces = [piece for _, piece in self._layout.constant]
        self._arrays = [(*a, len(a[3]) == 1) for a in self._layout.arrays]
        self._fields = [
            (name, list(shape), int(np.prod(shape, dtype=np.int64)) * 8, tuple(shape))
            for name, shape in shapes.items()
        ]

    def read(self, payload: bytes, step: int) -> dict[str, np.ndarray] | None:
        lay = self._layout
        if len(payload) == self._size and all(map(payload.startswith, self._pieces, self._at)):
            if _STEP.unpack_from(payload, lay.step_at)[0] != step:
                return None
            return {
                name: np.frombuffer(payload, _F8, n, o)
                if flat
                else np.frombuffer(payload, _F8, n, o).reshape(shape)
                for name, o, n, shape, flat in self._arrays
            }
        return self._parse(payload, step)

    def _parse(self, payload: bytes, step: int) -> dict[str, np.ndarray] | None:
        try:
            m = msgpack.unpackb(payload, raw=False, strict_map_key=True, ext_hook=_no_ext)
            if (
                m["v"] != self._version
                or (self.group is not None and m["group"] != self.group)
                or m["run"] != self.run_id
                or m["kind"] != "fields"
                or m["from"] != self.sender
                or m["step"] != step
                or type(m["step"]) is not int
            ):
                return None
            raw = m["fields"]
            out = {}
            for name, shape, nbytes, tshape in self._fields:
                a = raw[name]
                data = a["data"]
                if (
                    len(a) != 3
                    or a["dtype"] != "<f8"
                    or a["shape"] != shape
                    or type(data) is not bytes
                    or len(data) != nbytes
                ):
                    return None
                arr = np.frombuffer(data, dtype=_F8)
                out[name] = arr if len(tshape) == 1 else arr.reshape(tshape)
            return out
        except Exception:  # anything unexpected: the slow path names it
            return None
