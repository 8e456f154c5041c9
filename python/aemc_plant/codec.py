"""Protocol v1 codec for the plant side: decodes `cmd` (and `meas`, for the agreement test)
with the same verdicts and reasons as the C++ codec (proto/src/codec.cpp, docs/protocol.md),
and encodes `meas` and `status` canonically (compact, sorted keys).

Every decoder returns (message, None) or (None, Reject); a Reject names the reason (the C++
codec's counter name), the JSON path of the field and a detail with the value.
"""
import json
import math

VERSION = 1
MAX_DEPTH = 64  # nesting deeper than this is malformed_json (kMaxDepth in codec.cpp)

_I64_MIN = -(1 << 63)
_I64_MAX = (1 << 63) - 1
_U64_MAX = (1 << 64) - 1

REASONS = ("too_large", "malformed_json", "not_object", "wrong_version", "missing_field",
           "unknown_field", "wrong_type", "non_finite", "out_of_range", "wrong_size",
           "conflicting_fields")


class Limits:
    """Per-plant sizes, as aemc::proto::Limits (defaults equal)."""

    def __init__(self, ny=1, nu=1, max_horizon=32, max_payload_bytes=4096):
        for name, value, lo in (("ny", ny, 1), ("nu", nu, 1), ("max_horizon", max_horizon, 0),
                                ("max_payload_bytes", max_payload_bytes, 1)):
            if not isinstance(value, int) or isinstance(value, bool) or value < lo:
                raise ValueError("limits.%s: %r must be an integer >= %d" % (name, value, lo))
        self.ny = ny
        self.nu = nu
        self.max_horizon = max_horizon
        self.max_payload_bytes = max_payload_bytes


class Reject(Exception):
    def __init__(self, reason, field, detail):
        super().__init__("%s%s: %s" % (reason, " at " + field if field else "", detail))
        assert reason in REASONS
        self.reason = reason
        self.field = field
        self.detail = detail


class Cmd:
    __slots__ = ("seq", "in_reply_to", "t_us", "apply_at_us", "u", "horizon_dt_us",
                 "horizon_u", "valid_us")

    def __init__(self, seq=0, in_reply_to=0, t_us=0, apply_at_us=0, u=(), horizon_dt_us=0,
                 horizon_u=(), valid_us=0):
        self.seq = seq
        self.in_reply_to = in_reply_to
        self.t_us = t_us
        self.apply_at_us = apply_at_us
        self.u = list(u)
        self.horizon_dt_us = horizon_dt_us
        self.horizon_u = [list(r) for r in horizon_u]
        self.valid_us = valid_us


class Meas:
    __slots__ = ("seq", "t_us", "ticks", "y", "ch", "applied")

    def __init__(self, seq=0, t_us=None, y=(), ch=0, applied=None, ticks=None):
        self.seq = seq
        self.t_us = t_us
        self.ticks = ticks
        self.y = list(y)
        self.ch = ch
        self.applied = applied  # (seq, t_us) or None


# ---------------------------------------------------------------------------------------------
# JSON text rules. nlohmann (the C++ codec's parser) keeps integer literals in [-2^63, 2^64)
# as integers and others as doubles; a literal that overflows double is a parse error there.

class _BigInt(float):
    """An integer literal outside the 64-bit range, held as a double as nlohmann holds it."""


class _TextError(Exception):
    def __init__(self, reason, detail):
        super().__init__(detail)
        self.reason = reason


def _parse_int(text):
    if len(text) <= 21:
        v = int(text)
        if _I64_MIN <= v <= _U64_MAX:
            return v
    f = float(text)
    if math.isinf(f):
        raise _TextError("non_finite", "number %s is not finite (overflows double)" % text[:40])
    return _BigInt(f)


def _parse_float(text):
    f = float(text)
    if math.isinf(f):
        raise _TextError("non_finite", "number %s is not finite (overflows double)" % text[:40])
    return f


def _parse_constant(name):
    raise _TextError("malformed_json", "%s is not JSON" % name)


def _no_duplicates(pairs):
    obj = {}
    for key, value in pairs:
        if key in obj:
            raise _TextError("malformed_json", "duplicate key %r" % key[:40])
        obj[key] = value
    return obj


def _check_text(value, depth=0):
    """Depth and string rules the Python parser does not apply: nesting, lone surrogates."""
    if isinstance(value, (dict, list)):
        depth += 1
        if depth > MAX_DEPTH:
            raise _TextError("malformed_json", "nesting deeper than %d levels" % MAX_DEPTH)
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for k, v in items:
            if isinstance(k, str):
                k.encode("utf-8")
            _check_text(v, depth)
    elif isinstance(value, str):
        value.encode("utf-8")  # raises on a lone surrogate escape


def parse(payload, limits):
    """Bytes (or str) -> the JSON object, with the size, text, object and version checks."""
    if isinstance(payload, str):
        payload = payload.encode("utf-8", "surrogatepass")
    if len(payload) > limits.max_payload_bytes:
        raise Reject("too_large", "", "payload of %d bytes exceeds the limit of %d" %
                     (len(payload), limits.max_payload_bytes))
    try:
        text = payload.decode("utf-8")
        if text.startswith("\ufeff"):  # RFC 8259 8.1: a leading byte order mark is ignored
            text = text[1:]
        root = json.loads(text, object_pairs_hook=_no_duplicates, parse_int=_parse_int,
                          parse_float=_parse_float, parse_constant=_parse_constant)
        _check_text(root)
    except _TextError as e:
        raise Reject(e.reason, "", str(e)) from None
    except (ValueError, UnicodeError, RecursionError) as e:
        raise Reject("malformed_json", "", str(e)[:160]) from None
    if not isinstance(root, dict):
        raise Reject("not_object", "", "expected a JSON object, got %s" % _kind(root))
    if "v" not in root:
        raise Reject("missing_field", "v", 'required field "v" is absent')
    v = root["v"]
    if not _is_int(v):
        _not_integer(v, "v")
    if v != VERSION:
        raise Reject("wrong_version", "v", "version %r is not supported; this codec speaks %d" %
                     (v, VERSION))
    return root


# ---------------------------------------------------------------------------------------------
# Field readers, in the C++ codec's order.

def _kind(j):
    if j is None:
        return "null"
    if isinstance(j, bool):
        return "boolean"
    if isinstance(j, (int, float)):
        return "number"
    if isinstance(j, str):
        return "string"
    if isinstance(j, list):
        return "array"
    return "object"


def _show(j):
    return json.dumps(j)[:60]


def _is_int(j):
    return isinstance(j, int) and not isinstance(j, bool)


def _is_number(j):
    return isinstance(j, (int, float)) and not isinstance(j, bool)


def _member(path, key):
    return key if not path else path + "." + key


def _not_integer(j, path):
    if isinstance(j, float):
        if math.floor(j) == j and (j >= 2.0 ** 64 or j < -2.0 ** 63):
            raise Reject("out_of_range", path, "%s is outside the 64-bit integer range" % _show(j))
        raise Reject("wrong_type", path, "expected integer, got number %s (write integers without "
                     "fraction or exponent)" % _show(j))
    raise Reject("wrong_type", path, "expected integer, got %s %s" % (_kind(j), _show(j)))


def _read_int(j, path, lo, hi):
    if not _is_int(j):
        _not_integer(j, path)
    if not lo <= j <= hi:
        raise Reject("out_of_range", path, "%s is outside [%d, %d]" % (_show(j), lo, hi))
    return j


def _read_uint(j, path, hi):
    return _read_int(j, path, 0, hi)


def _read_number(j, path):
    if not _is_number(j):
        raise Reject("wrong_type", path, "expected number, got %s %s" % (_kind(j), _show(j)))
    return float(j)


def _expect(j, typ, path, name):
    if not isinstance(j, typ):
        raise Reject("wrong_type", path, "expected %s, got %s %s" % (name, _kind(j), _show(j)))


def _check_size(arr, path, lo, hi):
    if not lo <= len(arr) <= hi:
        raise Reject("wrong_size", path, "%s has %d elements, expected %s" %
                     (path, len(arr), lo if lo == hi else "%d..%d" % (lo, hi)))


def _read_vector(j, path, n):
    _expect(j, list, path, "array")
    _check_size(j, path, n, n)
    return [_read_number(x, "%s[%d]" % (path, i)) for i, x in enumerate(j)]


def _check_keys(obj, path, allowed):
    for k in sorted(obj, key=lambda s: s.encode("utf-8", "surrogatepass")):
        if k not in allowed:
            raise Reject("unknown_field", _member(path, k),
                         'unknown field "%s"; allowed: %s' % (k[:40], ", ".join(allowed)))


def _required(obj, path, key):
    if key not in obj:
        f = _member(path, key)
        raise Reject("missing_field", f, 'required field "%s" is absent' % f)
    return obj[key]


def _decode(body, payload, limits):
    try:
        return body(parse(payload, limits), limits), None
    except Reject as r:
        return None, r


def _cmd_body(root, limits):
    _check_keys(root, "", ("v", "seq", "in_reply_to", "t_us", "apply_at_us", "u", "horizon",
                           "valid_us"))
    c = Cmd()
    c.seq = _read_uint(_required(root, "", "seq"), "seq", _U64_MAX)
    c.in_reply_to = _read_uint(_required(root, "", "in_reply_to"), "in_reply_to", _U64_MAX)
    c.t_us = _read_int(_required(root, "", "t_us"), "t_us", _I64_MIN, _I64_MAX)
    c.apply_at_us = _read_int(_required(root, "", "apply_at_us"), "apply_at_us", 0, _I64_MAX)
    c.u = _read_vector(_required(root, "", "u"), "u", limits.nu)
    if "horizon" in root:
        h = root["horizon"]
        _expect(h, dict, "horizon", "object")
        _check_keys(h, "horizon", ("dt_us", "u"))
        c.horizon_dt_us = _read_int(_required(h, "horizon", "dt_us"), "horizon.dt_us", 1,
                                    _I64_MAX)
        hu = _required(h, "horizon", "u")
        _expect(hu, list, "horizon.u", "array")
        _check_size(hu, "horizon.u", 1, limits.max_horizon)
        c.horizon_u = [_read_vector(row, "horizon.u[%d]" % i, limits.nu)
                       for i, row in enumerate(hu)]
    c.valid_us = _read_int(_required(root, "", "valid_us"), "valid_us", 1, _I64_MAX)
    return c


def _meas_body(root, limits):
    _check_keys(root, "", ("v", "seq", "t_us", "ticks", "y", "ch", "applied"))
    m = Meas()
    m.seq = _read_uint(_required(root, "", "seq"), "seq", _U64_MAX)
    if "t_us" in root and "ticks" in root:
        raise Reject("conflicting_fields", "ticks",
                     "t_us and ticks are mutually exclusive; give exactly one")
    if "t_us" in root:
        m.t_us = _read_int(root["t_us"], "t_us", 0, _I64_MAX)
    elif "ticks" in root:
        m.ticks = _read_uint(root["ticks"], "ticks", (1 << 32) - 1)
    else:
        raise Reject("missing_field", "t_us", "one of t_us or ticks is required")
    m.y = _read_vector(_required(root, "", "y"), "y", limits.ny)
    if "ch" in root:
        m.ch = _read_uint(root["ch"], "ch", 15)
    if "applied" in root:
        a = root["applied"]
        _expect(a, dict, "applied", "object")
        _check_keys(a, "applied", ("seq", "t_us"))
        seq = _read_uint(_required(a, "applied", "seq"), "applied.seq", _U64_MAX)
        t = _read_int(_required(a, "applied", "t_us"), "applied.t_us", 0, _I64_MAX)
        m.applied = (seq, t)
    return m


def decode_cmd(payload, limits):
    """-> (Cmd, None) or (None, Reject)."""
    return _decode(_cmd_body, payload, limits)


def decode_meas(payload, limits):
    """-> (Meas, None) or (None, Reject)."""
    return _decode(_meas_body, payload, limits)


def _dumps(obj):
    return json.dumps(obj, separators=(",", ":"), sort_keys=True, allow_nan=False)


def encode_meas(m):
    """Canonical meas text; y must be finite (ValueError otherwise)."""
    obj = {"v": VERSION, "seq": m.seq, "y": [float(x) for x in m.y]}
    if m.ticks is not None:
        obj["ticks"] = m.ticks
    else:
        obj["t_us"] = m.t_us
    if m.ch:
        obj["ch"] = m.ch
    if m.applied is not None:
        obj["applied"] = {"seq": m.applied[0], "t_us": m.applied[1]}
    return _dumps(obj)


def encode_status(online, version=None):
    obj = {"v": VERSION, "state": "online" if online else "offline"}
    if version is not None:
        obj["version"] = version
    return _dumps(obj)
