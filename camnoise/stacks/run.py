"""One stack measurement in progress: its state, and the steps each frame goes through."""

from __future__ import annotations

import hashlib
import math

import numpy as np

from camnoise.errors import InvalidInputError, StackMismatchError
from camnoise.stacks.accumulate import INT_MAX_FRAMES, Accumulator, TileBuffers, accumulate_frame
from camnoise.stacks.binning import drift_pivot
from camnoise.stacks.checkpoint import StackState
from camnoise.stacks.corrections import (
    CORR_FRAMES,
    CORR_LAG,
    OutlierTest,
    central_crop,
    correlation_products,
    drift_is_significant,
    drift_ratio,
    drift_sample,
    mean_level,
    outlier_reference,
    phase_shift,
    registration_patch,
)
from camnoise.stacks.frames import StackItem
from camnoise.stacks.options import StackOptions

__all__ = ["StackRun", "fingerprint"]


def fingerprint(data: np.ndarray) -> str | None:
    """Digest a frame's pixels: equal for equal frames, different for two exposures.

    Every 61st sample; None for a frame those samples show constant (e.g. saturated),
    whose copies are no sign of a file given twice.
    """
    sample = np.ascontiguousarray(data).reshape(-1)[::61]
    if sample.size == 0 or sample.min() == sample.max():
        return None
    h = hashlib.blake2b(sample.tobytes(), digest_size=16)
    h.update(str((data.shape, data.dtype)).encode())
    return h.hexdigest()


class StackRun:
    """A measurement in progress: its ``state`` (fresh, or from a checkpoint) and options."""

    def __init__(self, state: StackState, options: StackOptions) -> None:
        self.state = state
        self.options = options
        self._buffers = TileBuffers()
        # black level in stored units: the drift ratio is of the signal above it, and a
        # correction scales the signal about it
        self.pivot = drift_pivot(state, options)

    @classmethod
    def start(cls, item: StackItem, options: StackOptions) -> StackRun:
        """Start a run whose geometry and normalization come from the first frame."""
        H, W, C = item.data.shape
        m = options.max_shift if options.registration == "phase" else 0
        if H <= 2 * m + 2 or W <= 2 * m + 2:
            msg = f"frames of {H}x{W} pixels are too small for registration with max_shift={m}"
            raise InvalidInputError(msg)
        shape = (H - 2 * m, W - 2 * m, C)
        L = 2 * CORR_LAG + 1
        track = options.outlier_sigma is not None
        state = StackState(
            pmin=np.full(shape, np.inf, dtype=np.float32) if track else None,
            pmax=np.full(shape, -np.inf, dtype=np.float32) if track else None,
            shape=shape, margin=m, offset=item.offset.copy(), scale=item.scale.copy(),
            clip=item.clip, channels=item.channels,
            acc=(Accumulator.empty_int(shape) if item.data.dtype in (np.uint8, np.uint16)
                 else Accumulator.empty(shape, per_pixel=False)),
            bad=np.zeros(shape, dtype=bool), corr=np.zeros((C, 2, 2, L, L)),
            dtype=str(item.data.dtype), exposure=item.meta.get("exposure"),
            meta0={k: v for k, v in item.meta.items() if k not in ("path", "index", "sha256")},
        )
        return cls(state, options)

    @property
    def total_done(self) -> int:
        """Frames consumed so far, both passes counted."""
        st = self.state
        return st.n_done if st.pass_no == 1 else len(st.idents) + st.n_done

    def check_match(self, item: StackItem, k: int) -> None:
        """Raise StackMismatchError unless frame ``k`` matches the first frame."""
        st = self.state
        H, W, C = item.data.shape
        m = st.margin
        want = (st.shape[0] + 2 * m, st.shape[1] + 2 * m, st.shape[2])
        problems = []
        if (H, W, C) != want:
            problems.append(f"shape {(H, W, C)} != {want}")
        if str(item.data.dtype) != st.dtype:
            problems.append(f"dtype {item.data.dtype} != {st.dtype}")
        if not np.allclose(item.offset, st.offset) or not np.allclose(item.scale, st.scale):
            problems.append(
                "black/white level or bit depth differ "
                f"(offset {item.offset.tolist()} vs {st.offset.tolist()}, "
                f"scale {item.scale.tolist()} vs {st.scale.tolist()})"
            )
        exp = item.meta.get("exposure")
        if (
            exp is not None
            and st.exposure is not None
            and not math.isclose(float(exp), float(st.exposure), rel_tol=1e-6)
        ):
            problems.append(f"exposure {exp} != {st.exposure}")
        if problems:
            msg = f"frame {k} ({item.ident}) does not match the first frame: " + "; ".join(
                problems
            )
            raise StackMismatchError(msg)
        if st.pass_no == 1:
            self._check_new(item, k)

    def _check_new(self, item: StackItem, k: int) -> None:
        """Refuse a frame whose pixels equal an earlier frame's (a file given twice)."""
        st = self.state
        print_ = fingerprint(item.data)
        if print_ is not None and print_ in st.fingerprints:
            j = st.fingerprints.index(print_)
            same = "is the same file as" if item.ident == st.idents[j] else "has the pixels of"
            msg = (f"frame {k} ({item.ident}) {same} frame {j} ({st.idents[j]}): a stack "
                   "measures noise from repeated exposures, and a frame given twice has none "
                   "between its copies (σ would read low); remove the duplicate")
            raise StackMismatchError(msg)
        st.fingerprints.append(print_ or "")

    # ------------------------------------------------------------------ one frame
    def add_frame(self, item: StackItem, k: int) -> None:
        """Register, drift-correct and accumulate frame ``k``."""
        st, opts = self.state, self.options
        data = self._registered(item.data, k)
        gain = self._drift_gain(data)
        acc = st.acc
        if acc.is_int and (gain != 1.0 or int(acc.count) + 1 > INT_MAX_FRAMES):
            acc.to_float(opts.tile_rows)
            st.float_from = st.n_done
        per_pixel = np.ndim(acc.count) > 0
        # correlation of the deviations from the running mean, on a central crop
        if not per_pixel and int(acc.count) + 1 >= 2 and st.corr_n < CORR_FRAMES:
            self._add_correlation(data, gain)
        extremes = None
        if st.pmin is not None and st.pmax is not None and st.pass_no == 1:
            extremes = (st.pmin, st.pmax)
        considered, rejected = accumulate_frame(
            acc, data, bad=st.bad, clip=st.clip, offset=st.offset, pivot=self.pivot, gain=gain,
            tile_rows=opts.tile_rows, buffers=self._buffers, extremes=extremes,
            inliers=self._outlier_test() if per_pixel else None,
        )
        st.considered += considered
        st.rejected += rejected
        st.n_done += 1
        if st.pass_no == 1:
            st.idents.append(item.ident)

    def _registered(self, data: np.ndarray, k: int) -> np.ndarray:
        st = self.state
        if self.options.registration != "phase":
            return data
        m = st.margin
        if st.pass_no == 2:
            dy, dx = (round(v) for v in st.shifts[st.n_done][:2])
        else:
            patch = registration_patch(data)
            if st.ref_patch is None:
                st.ref_patch = patch
                fy = fx = 0.0
            else:
                fy, fx = phase_shift(st.ref_patch, patch)
                if abs(fx) > m + 0.5 or abs(fy) > m + 0.5:
                    msg = (
                        f"frame {k} is shifted by ({fy:.1f}, {fx:.1f}) pixels (rows, columns), "
                        f"more than max_shift={m}; raise max_shift or check the stack"
                    )
                    raise StackMismatchError(msg)
            dy, dx = round(fy), round(fx)
            st.shifts.append([fy, fx])
        return data[m + dy : data.shape[0] - m + dy, m + dx : data.shape[1] - m + dx]

    def _drift_gain(self, data: np.ndarray) -> float:
        """Measure the frame's drift ratio (pass 1) and return the gain that undoes it."""
        st, opts = self.state, self.options
        if opts.drift == "none":
            return 1.0
        if st.pass_no == 2:
            ratio = st.ratios[st.n_done]
        else:
            sample = drift_sample(data, self.pivot, st.scale, st.clip)
            if st.ref_sub is None:
                st.ref_sub = sample
                st.ref_level = mean_level(sample)[0]
                ratio, se = 1.0, 0.0
            else:
                ratio, se = drift_ratio(sample, st.ref_sub)
            st.ratios.append(ratio)
            st.ratio_se.append(se)
        if opts.drift == "correct" and drift_is_significant(ratio, st.ratio_se[st.n_done]):
            if st.pass_no == 1:
                st.corrected.append(st.n_done)
            return 1.0 / ratio
        return 1.0

    def _add_correlation(self, data: np.ndarray, gain: float) -> None:
        st = self.state
        rs, cs = central_crop(st.shape)
        x = data[rs, cs].astype(np.float64)
        if gain != 1.0:
            x = (x - self.pivot) * gain + self.pivot
        dev = x - st.acc.mean_rows(rs, cs)
        st.corr += correlation_products(dev, st.bad[rs, cs])
        st.corr_n += 1

    def _outlier_test(self) -> OutlierTest:
        st = self.state
        if st.pass1_mean is None or st.pass1_sigma is None or self.options.outlier_sigma is None:
            msg = "outlier pass 2 started without pass-1 statistics"  # pragma: no cover
            raise RuntimeError(msg)
        return OutlierTest(st.pass1_mean, st.pass1_sigma, st.offset, st.scale,
                           self.options.outlier_sigma, len(st.idents))

    # ------------------------------------------------------------------ passes
    def start_outlier_pass(self) -> None:
        """Freeze the pass-1 reference and robust σ; reset the accumulators for pass 2."""
        st = self.state
        st.acc.to_float(self.options.tile_rows)  # pass 2 needs the pass-1 mean as an array
        extremes = None if st.pmin is None or st.pmax is None else (st.pmin, st.pmax)
        st.pass1_mean, st.pass1_sigma = outlier_reference(
            st.acc, st.bad, st.offset, st.scale, extremes
        )
        st.pmin = st.pmax = None
        st.acc = Accumulator.empty(st.shape, per_pixel=True)
        st.bad = np.zeros(st.shape, dtype=bool)
        st.pass_no = 2
        st.n_done = 0
        st.ref_patch = None
