"""The Rerun sink's samples: checks of what a caller logs, buffers, and the per-part columns sent.

``ColumnWriter`` takes the items a ``RerunSink`` queued (a split, a joint state, a node's sample),
checks what was not checked in the caller's thread, buffers them per group of entities and sends
them as columns (``send_columns``) under the entity tree of ``rerun_sink``'s doc: the parts and the
§4.2 error per joint, the windowed RMS error, the tolerance line, the joint states per prefix and
the arm's pose (throttled to POSE_PERIOD_S of stamp time). It runs under the sink's send lock.
"""
from __future__ import annotations

import numpy as np
import rerun as rr

from ..dynamics.errors import LedynError
from .rerun_layout import PARTS, RESERVED, STATE_FIELDS, TIMELINE, TOLERANCE_PCT, entity_part

POSE_PERIOD_S = 1.0 / 30.0      # the 3D pose is logged at most this often in stamp time


class RerunSinkError(LedynError):
    """A bad target, bad arguments or data, or a sink that cannot be opened. Names the field."""

    def __init__(self, message: str, *, field: str | None = None):
        self.field = field
        super().__init__(f"rerun sink {field}: {message}" if field else f"rerun sink: {message}")


# ----------------------------------------------------------------------------------- validation

def check_stamp(value, field: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise RerunSinkError(f"must be an integer number of nanoseconds, got {value!r}", field=field)
    if value < 0 or value >= 2 ** 63:
        raise RerunSinkError(f"must be in [0, 2^63) ns, got {value}", field=field)
    return int(value)


def check_vector(value, n: int, field: str, finite: bool = True, batch: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise RerunSinkError(f"must be numbers, got {type(value).__name__}", field=field) from None
    shape = (n,) if batch is None else (batch, n)
    if a.shape != shape:
        raise RerunSinkError(f"must have shape {shape}, got {a.shape}", field=field)
    if finite and not np.all(np.isfinite(a)):
        raise RerunSinkError("contains NaN or inf", field=field)
    return a


def check_split(split, n: int, batch: int | None, field: str) -> dict[str, np.ndarray]:
    out = {}
    for part in PARTS:
        if not hasattr(split, part):
            raise RerunSinkError(f"has no '{part}' (expected .inertial .coriolis .gravity .total)",
                                 field=field)
        out[part] = check_vector(getattr(split, part), n, f"{field}.{part}", batch=batch)
    return out


def check_errors(error_pct, n: int, batch: int | None, field: str) -> np.ndarray:
    if error_pct is None:
        return np.full((n,) if batch is None else (batch, n), np.nan)
    e = check_vector(error_pct, n, field, finite=False, batch=batch)
    if np.any(np.isnan(e)) or np.any(e < 0):
        raise RerunSinkError("must be ≥ 0 (NaN is not an error value)", field=field)
    # +inf (f2 = 0 with a Coriolis part) has no place on a plot: leave a gap there
    return np.where(np.isfinite(e), e, np.nan)


def check_prefix(prefix) -> str:
    if not isinstance(prefix, str) or not prefix or prefix.strip("/") in RESERVED:
        raise RerunSinkError(f"must be a non-empty name other than {'/'.join(RESERVED)}, "
                             f"got {prefix!r}", field="prefix")
    return "/".join(entity_part(p) for p in prefix.strip("/").split("/") if p)


class _Parts:
    """The four parts of one sample, as ``check_split`` reads them."""
    __slots__ = PARTS

    def __init__(self, inertial, coriolis, gravity, total):
        self.inertial, self.coriolis, self.gravity, self.total = inertial, coriolis, gravity, total


# ----------------------------------------------------------------------------------- buffers

class _Columns:
    """Samples of one group of entities waiting to be sent as columns."""

    def __init__(self):
        self.stamps: list[int] = []
        self.values: dict[str, list[np.ndarray]] = {}

    def add(self, stamp: int, **arrays):
        self.stamps.append(stamp)
        for k, v in arrays.items():
            self.values.setdefault(k, []).append(v)

    def take(self):
        stamps, values = np.asarray(self.stamps, dtype=np.int64), {
            k: np.stack(v) for k, v in self.values.items()}
        self.stamps, self.values = [], {}
        return stamps, values


class _WindowedRms:
    """100·RMS(C)/RMS(F) per joint over the samples of the last ``window_ns`` of stamp time, kept
    across batches (a stamp going backwards starts the window again)."""

    def __init__(self, window_ns: int, n: int):
        self.window_ns = window_ns
        self.t = np.zeros(0, dtype=np.int64)
        self.c2 = np.zeros((0, n))
        self.f2 = np.zeros((0, n))

    def __call__(self, stamps: np.ndarray, coriolis: np.ndarray, total: np.ndarray) -> np.ndarray:
        if self.t.size and stamps.size and stamps[0] < self.t[-1]:
            self.t, self.c2, self.f2 = self.t[:0], self.c2[:0], self.f2[:0]
        t = np.concatenate([self.t, stamps])
        c2 = np.concatenate([self.c2, coriolis ** 2])
        f2 = np.concatenate([self.f2, total ** 2])
        if np.any(np.diff(t) < 0):          # not in stamp order within the batch: sort it for the window
            order = np.argsort(t, kind="stable")
            t, c2, f2 = t[order], c2[order], f2[order]
        zero = np.zeros((1, c2.shape[1]))
        C = np.concatenate([zero, np.cumsum(c2, axis=0)])
        F = np.concatenate([zero, np.cumsum(f2, axis=0)])
        first = np.searchsorted(t, stamps - self.window_ns, side="right")
        last = np.searchsorted(t, stamps, side="right")
        sc, sf = np.maximum(C[last] - C[first], 0.0), np.maximum(F[last] - F[first], 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = 100.0 * np.sqrt(sc / sf)
        keep = t > t[-1] - self.window_ns if t.size else slice(0, 0)
        self.t, self.c2, self.f2 = t[keep], c2[keep], f2[keep]
        return np.where(np.isfinite(ratio), ratio, np.nan)


def time_column(stamps):
    return [rr.TimeColumn(TIMELINE, timestamp=np.asarray(stamps, dtype="datetime64[ns]"))]


# ----------------------------------------------------------------------------------- the writer

class ColumnWriter:
    """Buffers a sink's samples and sends them as columns on ``layout.rec`` (see the module doc).

    ``counts`` is the sink's dict (this adds "rejected" and "dropped"); ``last_rejection`` says why
    the last queued sample was refused."""

    def __init__(self, layout, n: int, counts: dict, *, model=None, rms_window_s: float = 1.0):
        self.layout = layout
        self.rec = layout.rec
        self.n = n
        self.model = model
        self.counts = counts
        self.last_rejection: str | None = None
        self.split_buf = _Columns()
        self.state_bufs: dict[str, _Columns] = {}
        self.pose_buf = _Columns()
        self.rms = _WindowedRms(int(rms_window_s * 1e9), n)
        self._last_pose_ns: int | None = None

    # ---- taking queued items
    def take(self, item) -> None:
        kind = item[0]
        if kind == "split":
            _, t, parts, err = item
            self.layout.note_split()
            self.split_buf.add(t, error=err, **parts)
        elif kind == "state":
            self._take_state(*item[1:])
        else:
            _, t, inertial, coriolis, gravity, total, error_pct, q, qd, prefix = item
            try:
                t = check_stamp(t, "stamp_ns")
                parts = check_split(_Parts(inertial, coriolis, gravity, total), self.n, None, "split")
                err = check_errors(error_pct, self.n, None, "error_pct")
                q, qd, prefix = check_vector(q, self.n, "q"), check_vector(qd, self.n, "qd"), check_prefix(prefix)
            except RerunSinkError as e:
                self.counts["rejected"] += 1
                self.last_rejection = str(e)
                return
            self.layout.note_split()
            self.split_buf.add(t, error=err, **parts)
            self._take_state(t, prefix, q, qd, None)

    def _take_state(self, t: int, prefix: str, q, qd, eff):
        if prefix not in self.state_bufs:
            self.state_bufs[prefix] = _Columns()
            self.layout.add_prefix(prefix, eff is not None)
        self.state_bufs[prefix].add(t, q=q, qd=qd, effort=np.full(self.n, np.nan) if eff is None else eff)
        if self.model is not None and (self._last_pose_ns is None or t < self._last_pose_ns
                                       or t - self._last_pose_ns >= POSE_PERIOD_S * 1e9):
            self._last_pose_ns = t
            self.pose_buf.add(t, q=q)

    # ---- sending what is buffered
    def send(self) -> None:
        """Send every buffered sample."""
        split, states, pose = self._take_buffers()
        if split is not None:
            stamps, v = split
            err = v.pop("error")
            self.send_split(stamps, v, None if np.all(np.isnan(err)) else err)
        for prefix, (stamps, v) in states.items():
            idx = time_column(stamps)
            for i, j in enumerate(self.layout.joints):
                for fld in STATE_FIELDS:
                    col = v[fld][:, i]
                    if fld == "effort" and np.all(np.isnan(col)):
                        continue
                    self.rec.send_columns(f"{prefix}/{j}/{fld}", indexes=idx,
                                          columns=rr.Scalars.columns(scalars=col))
        if pose is not None:
            stamps, v = pose
            self._send_pose(stamps, v["q"])

    def drop(self) -> None:
        """Nobody to send to (a lost viewer): count the split samples dropped, keep the RMS window."""
        split, _, _ = self._take_buffers()
        if split is not None:
            self.counts["dropped"] += len(split[0])
            self.rms(split[0], split[1]["coriolis"], split[1]["total"])

    def _take_buffers(self):
        split = self.split_buf.take() if self.split_buf.stamps else None
        states = {p: b.take() for p, b in self.state_bufs.items() if b.stamps}
        pose = self.pose_buf.take() if self.pose_buf.stamps else None
        return split, states, pose

    def send_split(self, stamps, parts, err) -> None:
        """The parts, the error (when not None) and the windowed RMS error of N samples."""
        idx = time_column(stamps)
        rms = self.rms(stamps, parts["coriolis"], parts["total"])
        for i, j in enumerate(self.layout.joints):
            for part in PARTS:
                self.rec.send_columns(f"torque/{j}/{part}", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=parts[part][:, i]))
            if err is not None:
                self.rec.send_columns(f"error/{j}", indexes=idx, columns=rr.Scalars.columns(scalars=err[:, i]))
            self.rec.send_columns(f"error_rms/{j}", indexes=idx, columns=rr.Scalars.columns(scalars=rms[:, i]))
        ends = np.array([stamps.min(), stamps.max()])
        self.rec.send_columns("tolerance", indexes=time_column(ends),
                              columns=rr.Scalars.columns(scalars=np.full(2, TOLERANCE_PCT)))

    def _send_pose(self, stamps, q):
        from ..dynamics import link_transforms
        H = link_transforms(self.model, q)                      # (N, n, 4, 4)
        idx = time_column(stamps)
        for i, link in enumerate(self.layout.links):
            self.rec.send_columns(f"arm/{link}", indexes=idx, columns=rr.Transform3D.columns(
                translation=H[:, i, :3, 3], mat3x3=H[:, i, :3, :3]))
        origins = np.concatenate([np.zeros((len(stamps), 1, 3)), H[:, :, :3, 3]], axis=1)
        for t, pts in zip(stamps, origins):   # a strip per sample (few: the pose is throttled)
            self.rec.set_time(TIMELINE, timestamp=np.datetime64(int(t), "ns"))
            self.rec.log("arm/skeleton", rr.LineStrips3D([pts], radii=[0.01], colors=[(120, 120, 255)]))
        self.rec.reset_time()
