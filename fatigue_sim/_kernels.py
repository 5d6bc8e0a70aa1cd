"""Numeric kernels: the one dynamics implementation.

`simulate`, the Gymnasium environments and the identifier all call these functions, so that a
trajectory produced by any of them follows exactly the discrete-time order of DESIGN.md §3.3.

Conventions
-----------
Road tables hold knots at stations ``s = i * ds`` (``i = 0 .. n-1``): position ``RX, RY``,
unit tangent ``RTX, RTY`` and curvature ``RK``. Several roads are concatenated; a road is
addressed by its offset ``off`` into the arrays, its knot count ``n`` and its spacing ``ds``.
Between knots the centreline is the cubic Hermite interpolant of position with the exact
tangents as derivatives (error ~ ds^4 kappa^3 / 384, about 1e-9 m at ds = 0.25 m, R = 40 m);
outside the table it is extended along the end tangents.

Vehicle parameters are packed as ``(m, Iz, a, b, k1, k2, i)``. Driver parameters are packed as
``(Tp, Th, td, noise_std, form, blend, u_min)`` with ``form`` 0 = neural (eq. 3), 1 = correction
(eq. 2).

No ``fastmath``: every call site must produce bit-identical numbers.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

from . import linear

_JIT = {"cache": True, "nogil": True}
# Serial helpers are inlined into their callers at numba-IR level: a call between compiled
# functions passes every array as its exploded fields and blocks LLVM's scheduling across it;
# inlining made closed_loop_kernel 1.7x faster with bit-identical results (no fastmath).
_INLINE = {**_JIT, "inline": "always"}
# A plain (serial) compiled function keeps a reference count on every array it hands to an
# inlined helper: an atomic increment and decrement per array per call, which LLVM's refcount
# pruning cannot remove across the helpers' branches (road_eval: 35 ns against 5 ns in the
# body of a parallel loop, which borrows its arrays). Loops that allocate nothing are compiled
# without numba's runtime (no reference counts at all); their callers own the arrays.
_NO_NRT = {**_JIT, "_nrt": False}

# Packed-parameter layouts (column indices).
VEH_M, VEH_IZ, VEH_A, VEH_B, VEH_K1, VEH_K2, VEH_I = range(7)
N_VEH = 7
DRV_TP, DRV_TH, DRV_TD, DRV_NOISE, DRV_FORM, DRV_BLEND, DRV_UMIN = range(7)
N_DRV = 7
FORM_NEURAL = 0
FORM_CORRECTION = 1

KERNEL_SOURCES: tuple[str, ...] = (__file__, linear.__file__)
"""Files whose code the kernels compile inline (this module and :mod:`fatigue_sim.linear`)."""


def drop_stale_cache(module_file: str, *dependencies: str) -> None:
    """Delete numba cache files of ``module_file`` older than any of ``dependencies``.

    Numba's on-disk cache does not track calls into other files, and the serial helpers here
    (with the linear model they compile from :mod:`fatigue_sim.linear`) are compiled inline
    into their callers: a module whose kernels call this one calls
    ``drop_stale_cache(__file__, _kernels.__file__)`` at import so that it never runs machine
    code built from older sources. Naming this module stands for all of
    :data:`KERNEL_SOURCES` (the dependency is transitive).
    """
    deps: list[str] = []
    for d in dependencies:
        deps.extend(KERNEL_SOURCES if Path(d) == Path(__file__) else (d,))
    try:
        here = Path(module_file)
        newest = max(Path(d).stat().st_mtime for d in deps)
        for cache_dir in numba_cache_dirs(module_file):
            if not cache_dir.is_dir():
                continue
            for f in cache_dir.glob(here.stem + ".*.nb[ic]"):
                try:
                    if f.stat().st_mtime < newest:
                        f.unlink()
                except OSError:
                    pass
    except (OSError, ValueError):
        pass


def _probe() -> None:
    """A function for numba's cache locators to locate (they read its first line number)."""


def numba_cache_dirs(module_file: str) -> list[Path]:
    """Every directory numba may keep ``module_file``'s cached kernels in: the one its cache
    locators choose (``NUMBA_CACHE_DIR`` when set, the in-tree ``__pycache__``, the user-wide
    cache of a read-only install, ...) and the in-tree ``__pycache__``."""
    dirs = [Path(module_file).parent / "__pycache__"]
    try:
        from numba.core import caching

        impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
        for cls in impl._locator_classes:
            try:
                loc = cls.from_function(_probe, str(module_file))
            except Exception:  # a locator that does not apply to this file
                continue
            if loc is not None:
                path = Path(loc.get_cache_path())
                if path not in dirs:
                    dirs.append(path)
    except (ImportError, AttributeError):  # another numba layout: the in-tree cache only
        pass
    return dirs


drop_stale_cache(__file__, linear.__file__)


# --------------------------------------------------------------------------------------------
# threads of a launch
# --------------------------------------------------------------------------------------------
SPEED_MAP_COST = 0.3
"""One step of :func:`speed_maps` (a cache test and six stores), in closed-loop steps."""
PARALLEL_MIN_STEPS = 24_000
"""Vehicle-steps of work per thread below which a parallel kernel runs on fewer threads.

A parallel region costs a wake-up and a barrier of every thread of the team; on a busy host the
barrier waits until each thread has been scheduled, which can take milliseconds (a 60-s episode
is 6,000 steps, about 1 ms). Measured crossover: docs/design-notes.md, "No parallel penalty".
"""


def launch_threads(work: float, rows: int) -> int:
    """Numba threads for a parallel kernel over ``rows`` independent rows of ``work``
    vehicle-steps (or their equivalent) in all: at most one per row and one per
    :data:`PARALLEL_MIN_STEPS`, at most ``numba.get_num_threads()``."""
    avail = numba.get_num_threads()
    return max(1, min(avail, rows, int(work // PARALLEL_MIN_STEPS)))


@contextlib.contextmanager
def threads(n: int) -> Iterator[None]:
    """Run the parallel kernels launched inside on ``n`` numba threads (this thread only).

    One thread means no team at all with the OpenMP and TBB layers: the parallel loop runs in
    the calling thread, with the same machine code (results do not depend on the count).
    """
    prev = numba.get_num_threads()
    if n == prev:
        yield
        return
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(prev)

def launch(serial: Any, parallel: Any, work: float, rows: int, *args: Any) -> Any:
    """``serial(*args)`` in the calling thread when :func:`launch_threads` gives one thread,
    else ``parallel(*args)`` on that many numba threads.

    Both are compiled from the same row function, without fastmath, so the choice does not
    change the results (``tests/test_launch_threads.py``); the serial one never enters the
    threading layer (numba's workqueue layer runs even a one-thread launch on a worker).
    """
    nt = launch_threads(work, rows)
    if nt <= 1:
        return serial(*args)
    with threads(nt):
        return parallel(*args)


PROJECTION_TOL = 1e-10  # m, |along-track residual| at which the nearest-point search stops
MAX_NEWTON = 12
# Table indices that are non-negative by construction are cast to unsigned: numba wraps negative
# signed indices around (a sign test, a mask and a reload of the length per access, about a
# sixth of closed_loop_kernel's instructions); an unsigned index is used as it is.
_U1 = np.uint64(1)


# --------------------------------------------------------------------------------------------
# vehicle transfer-function coefficients (paper eq. 1; DESIGN.md §3.2)
# --------------------------------------------------------------------------------------------
tf_coefficients = njit(**_INLINE)(linear.tf_coefficients)
_state_matrix = njit(**_INLINE)(linear.state_matrix)
_lateral_accel = njit(**_INLINE)(linear.lateral_accel)
tq1 = njit(**_INLINE)(linear.tq1)
correction_time = njit(**_INLINE)(linear.correction_time)


@njit(**_INLINE)
def packed_tuple(p):
    """A packed parameter row (7 entries, vehicle or driver) as a tuple of floats.

    Kernels index their parameters inside the time loop: from a tuple they are plain values,
    while an array row is reloaded after every store to an output (it might alias) and a row
    view taken in the loop costs a reference-count update per step. Every helper that takes a
    packed row accepts either.
    """
    return (p[0], p[1], p[2], p[3], p[4], p[5], p[6])


@njit(**_INLINE)
def tf_coefficients_packed(p, u):
    return tf_coefficients(p[VEH_M], p[VEH_IZ], p[VEH_A], p[VEH_B], p[VEH_K1], p[VEH_K2],
                           p[VEH_I], u)


# --------------------------------------------------------------------------------------------
# road
# --------------------------------------------------------------------------------------------
@njit(**_INLINE)
def hermite_xy(RX, RY, RTX, RTY, j, t, ds):
    """Cubic Hermite position between knots j and j+1 at fraction t (the one formula)."""
    t2 = t * t
    omt = 1.0 - t
    h00 = (1.0 + 2.0 * t) * omt * omt
    h10 = t * omt * omt
    h01 = t2 * (3.0 - 2.0 * t)
    h11 = t2 * (t - 1.0)
    j0 = np.uint64(j)  # j >= 0 in every caller
    j1 = j0 + _U1
    x = h00 * RX[j0] + h10 * ds * RTX[j0] + h01 * RX[j1] + h11 * ds * RTX[j1]
    y = h00 * RY[j0] + h10 * ds * RTY[j0] + h01 * RY[j1] + h11 * ds * RTY[j1]
    return x, y


@njit(**_INLINE)
def road_eval(RX, RY, RTX, RTY, off, n, ds, s):
    """Position (x, y) and tangent (dx/ds, dy/ds) of the centreline at station s."""
    if s <= 0.0:
        return RX[off] + s * RTX[off], RY[off] + s * RTY[off], RTX[off], RTY[off]
    q = s * (1.0 / ds)  # as preview_row, which hoists the reciprocal out of its loop
    i = int(q)
    if i >= n - 1:
        j = off + n - 1
        e = s - (n - 1) * ds
        return RX[j] + e * RTX[j], RY[j] + e * RTY[j], RTX[j], RTY[j]
    t = q - i
    x, y = hermite_xy(RX, RY, RTX, RTY, off + i, t, ds)
    t2 = t * t
    d00 = 6.0 * (t2 - t)
    d10 = 3.0 * t2 - 4.0 * t + 1.0
    d11 = 3.0 * t2 - 2.0 * t
    j = np.uint64(off + i)  # s > 0: i >= 0
    j1 = j + _U1
    tx = d00 * (RX[j] - RX[j1]) / ds + d10 * RTX[j] + d11 * RTX[j1]
    ty = d00 * (RY[j] - RY[j1]) / ds + d10 * RTY[j] + d11 * RTY[j1]
    return x, y, tx, ty


@njit(**_INLINE)
def road_curvature(RK, off, n, ds, s):
    """Curvature at station s (linear between knots, constant outside)."""
    if s <= 0.0:
        return RK[off]
    q = s * (1.0 / ds)
    i = int(q)
    if i >= n - 1:
        return RK[off + n - 1]
    t = q - i
    j = np.uint64(off + i)  # s > 0: i >= 0
    return (1.0 - t) * RK[j] + t * RK[j + _U1]


@njit(**_INLINE)
def road_frame(RX, RY, RTX, RTY, off, n, ds, s):
    """Centreline point and unit tangent at s: the sensing frame of DESIGN.md §3.3."""
    cx, cy, tx, ty = road_eval(RX, RY, RTX, RTY, off, n, ds, s)
    inv = 1.0 / math.sqrt(tx * tx + ty * ty)
    return cx, cy, tx * inv, ty * inv


@njit(**_INLINE)
def project(RX, RY, RTX, RTY, RK, off, n, ds, x, y, s):
    """Nearest centreline point to (x, y) by Newton's method from the guess s.

    Returns (s, lateral offset, tx, ty, cx, cy) with the frame evaluated at the returned s.
    """
    cx, cy, tx, ty = road_frame(RX, RY, RTX, RTY, off, n, ds, s)
    for _ in range(MAX_NEWTON):
        dx = x - cx
        dy = y - cy
        along = dx * tx + dy * ty
        if abs(along) <= PROJECTION_TOL:
            break
        lat = dy * tx - dx * ty
        den = 1.0 - road_curvature(RK, off, n, ds, s) * lat
        if den < 0.2:
            den = 0.2
        s = s + along / den
        cx, cy, tx, ty = road_frame(RX, RY, RTX, RTY, off, n, ds, s)
    lat = (y - cy) * tx - (x - cx) * ty
    return s, lat, tx, ty, cx, cy


@njit(**_INLINE)
def preview_point(RX, RY, RTX, RTY, off, n, ds, s, u, tau, cx, cy, tx, ty):
    """Lateral coordinate, in the frame (cx, cy, tx, ty), of the centreline point at s + u*tau."""
    px, py, _, _ = road_eval(RX, RY, RTX, RTY, off, n, ds, s + u * tau)
    return (py - cy) * tx - (px - cx) * ty


@njit(**_INLINE)
def catmull_rom(p0, p1, p2, p3, t):
    """Uniform Catmull-Rom (C1) interpolation between p1 (t = 0) and p2 (t = 1)."""
    return 0.5 * (2.0 * p1 + (p2 - p0) * t
                  + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t * t
                  + (3.0 * (p1 - p2) + p3 - p0) * t * t * t)


@njit(**_INLINE)
def preview_fp(RX, RY, RTX, RTY, off, n, ds, s, u, Tp, dtau, cx, cy, tx, ty):
    """f_p: the preview profile at tau = Tp by Catmull-Rom over the grid tau_j = j * dtau."""
    q = Tp / dtau
    j = int(q)
    t = q - j
    p0 = preview_point(RX, RY, RTX, RTY, off, n, ds, s, u, (j - 1) * dtau, cx, cy, tx, ty)
    p1 = preview_point(RX, RY, RTX, RTY, off, n, ds, s, u, j * dtau, cx, cy, tx, ty)
    p2 = preview_point(RX, RY, RTX, RTY, off, n, ds, s, u, (j + 1) * dtau, cx, cy, tx, ty)
    p3 = preview_point(RX, RY, RTX, RTY, off, n, ds, s, u, (j + 2) * dtau, cx, cy, tx, ty)
    return catmull_rom(p0, p1, p2, p3, t)


@njit(**_INLINE)
def profile_fp(P, Tp, dtau):
    """f_p from a precomputed preview profile P[j] = P(j * dtau) (same arithmetic as preview_fp)."""
    q = Tp / dtau
    j = int(q)
    t = q - j
    return catmull_rom(P[j - 1], P[j], P[j + 1], P[j + 2], t)


@njit(parallel=True, **_JIT)
def project_many(RX, RY, RTX, RTY, RK, off, n, ds, x, y, s_guess, s_out, lat_out):
    for k in prange(x.shape[0]):
        s, lat, _, _, _, _ = project(RX, RY, RTX, RTY, RK, off, n, ds, x[k], y[k], s_guess[k])
        s_out[k] = s
        lat_out[k] = lat


_I32_LIMIT = 2 ** 31 - 1


def _preview_lanes(width: int):
    """The ``@intrinsic`` computing ``width`` preview points of :func:`preview_row`'s fast path."""

    def lanes_kernel(typingctx, RX, RY, RTX, RTY, off, j0, s, u, dtau, inv, ds, cx, cy, tx, ty):
        sig = types.UniTuple(types.float64, width)(RX, RY, RTX, RTY, off, j0, s, u, dtau, inv,
                                                   ds, cx, cy, tx, ty)

        def codegen(context, builder, sig, args):
            return _preview_lanes_ir(context, builder, sig, args, width)

        return sig, codegen

    # its own name in numba's typing errors and dumps
    lanes_kernel.__name__ = lanes_kernel.__qualname__ = f"preview_lanes_{width}"
    return intrinsic(lanes_kernel)


def _preview_lanes_ir(context, builder, sig, args, W):
    """LLVM IR of ``W`` preview points (see :data:`preview_quad`); returns the W-tuple."""
    tables, (off_, j0_, s_, u_, dtau_, inv_, ds_, cx_, cy_, tx_, ty_) = args[:4], args[4:]
    f8, i32, i64 = ir.DoubleType(), ir.IntType(32), ir.IntType(64)
    vWd, vWi, v2d = ir.VectorType(f8, W), ir.VectorType(i32, W), ir.VectorType(f8, 2)

    def lanes(*idx):
        return ir.Constant(ir.VectorType(i32, len(idx)), idx)

    def splat(x, ty=vWd):
        v = builder.insert_element(ir.Constant(ty, ir.Undefined), x, i32(0))
        return builder.shuffle_vector(v, v, lanes(*([0] * W)))

    def const(c):
        return ir.Constant(vWd, [c] * W)

    def concat(parts):  # [<n x double>] * k -> <k n x double>, pairwise
        while len(parts) > 1:
            n = parts[0].type.count
            parts = [builder.shuffle_vector(x, y, lanes(*range(2 * n)))
                     for x, y in zip(parts[::2], parts[1::2])]
        return parts[0]

    fm, fa, fs = builder.fmul, builder.fadd, builder.fsub
    data = [context.make_array(ty)(context, builder, value=a).data
            for ty, a in zip(sig.args[:4], tables)]
    j0v = builder.trunc(context.cast(builder, j0_, sig.args[5], types.int64), i32)
    jf = builder.sitofp(builder.add(splat(j0v, vWi), lanes(*range(W))), vWd)
    q = fm(fa(splat(s_), fm(splat(u_), fm(jf, splat(dtau_)))), splat(inv_))
    iq = builder.fptosi(q, vWi)
    t = fs(q, builder.sitofp(iq, vWd))
    base = context.cast(builder, off_, sig.args[4], types.int64)
    pairs = [[], [], [], []]  # per table, per lane: <knot i, knot i + 1>
    for lane in range(W):
        k = builder.add(base, builder.sext(builder.extract_element(iq, i32(lane)), i64))
        for tab, ptr in zip(pairs, data):
            load = builder.load(builder.bitcast(builder.gep(ptr, [k]), v2d.as_pointer()))
            load.align = 8
            tab.append(load)
    at_i, at_i1 = [], []
    for p in pairs:  # lanes (i0, i0+1, i1, i1+1, ...): the even ones are knot i, the odd i + 1
        lo, hi = concat(p[: W // 2]), concat(p[W // 2:])
        at_i.append(builder.shuffle_vector(lo, hi, lanes(*range(0, 2 * W, 2))))
        at_i1.append(builder.shuffle_vector(lo, hi, lanes(*range(1, 2 * W, 2))))
    (x0, y0, tx0, ty0), (x1, y1, tx1, ty1) = at_i, at_i1
    # hermite_xy, operation for operation
    t2 = fm(t, t)
    omt = fs(const(1.0), t)
    h00 = fm(fm(fa(const(1.0), fm(const(2.0), t)), omt), omt)
    h10 = fm(fm(t, omt), omt)
    h01 = fm(t2, fs(const(3.0), fm(const(2.0), t)))
    h11 = fm(t2, fs(t, const(1.0)))
    dsv = splat(ds_)
    h10d = fm(h10, dsv)
    h11d = fm(h11, dsv)
    x = fa(fa(fa(fm(h00, x0), fm(h10d, tx0)), fm(h01, x1)), fm(h11d, tx1))
    y = fa(fa(fa(fm(h00, y0), fm(h10d, ty0)), fm(h01, y1)), fm(h11d, ty1))
    lat = fs(fm(fs(y, splat(cy_)), splat(tx_)), fm(fs(x, splat(cx_)), splat(ty_)))
    return context.make_tuple(builder, sig.return_type,
                              [builder.extract_element(lat, i32(k)) for k in range(W)])


preview_quad = _preview_lanes(4)
preview_quad.__doc__ = """Preview points j0 .. j0+3 of :func:`preview_row`'s fast path, four lanes.

Returns the four lateral coordinates ``(y - cy) * tx - (x - cx) * ty`` of the centreline
points at stations ``s + u * ((j0 + k) * dtau)``, k = 0..3, each computed with the IEEE
operations of ``q = (s + u * (j * dtau)) * inv``, ``i = int(q)``, :func:`hermite_xy` at
``(off + i, q - i)``, in the same order: the same bits as the scalar path, lane by lane.

Written as LLVM vector IR because the loop vectoriser turns the knot loads into gathers
(real ones on Intel, scalar loads and inserts on AMD Zen): here each point's two adjacent
knots of each table are one 16-byte load, and in-register shuffles make the lanes. Knot
indices are 32-bit in the lanes (AVX2 has no packed double/int64 conversions); the caller
guarantees ``0 <= q < 2**31 - 1`` and that knots ``off + i`` and ``off + i + 1`` exist (the
condition of :func:`preview_row`'s fast path).
"""
preview_oct = _preview_lanes(8)
preview_oct.__doc__ = """:data:`preview_quad` eight points wide (an AVX-512 register each)."""


def _host_has_avx512() -> bool:
    """Whether numba compiles for this host and it has AVX-512F (8-wide lanes are native)."""
    from numba.core import config

    if config.CPU_NAME or config.CPU_FEATURES:  # a portable or foreign target: stay 4-wide
        return False
    from llvmlite import binding

    return bool(binding.get_host_cpu_features().get("avx512f", False))


_PREVIEW_OCT = _host_has_avx512()


@njit(**_INLINE)
def preview_row(RX, RY, RTX, RTY, off, n, ds, s, u, dtau, M, cx, cy, tx, ty, out, b, o0):
    """out[b, o0 + j] = P(j * dtau) for j = 0..M: the whole preview profile in one frame.

    Bit for bit ``preview_point(..., s, u, j * dtau, cx, cy, tx, ty)``. When every point lies
    inside the knot table (the usual case) the points are computed four at a time by
    :func:`preview_quad` (the same IEEE operations per point, lane by lane: the same bits) and
    the last ``(M + 1) % 4`` by :func:`hermite_xy`; the general path (a point before the start
    or beyond the end of the table) goes through ``road_eval``.
    """
    inv = 1.0 / ds
    if s > 0.0 and (s + u * (M * dtau)) * inv < n - 1 and n < _I32_LIMIT:
        j = 0
        while _PREVIEW_OCT and j + 8 <= M + 1:
            v8 = preview_oct(RX, RY, RTX, RTY, off, j, s, u, dtau, inv, ds, cx, cy, tx, ty)
            for k in range(8):
                out[b, o0 + j + k] = v8[k]
            j += 8
        while j + 4 <= M + 1:
            v4 = preview_quad(RX, RY, RTX, RTY, off, j, s, u, dtau, inv, ds, cx, cy, tx, ty)
            for k in range(4):
                out[b, o0 + j + k] = v4[k]
            j += 4
        for jj in range(j, M + 1):
            q = (s + u * (jj * dtau)) * inv
            i = int(q)
            x, y = hermite_xy(RX, RY, RTX, RTY, off + i, q - i, ds)
            out[b, o0 + jj] = (y - cy) * tx - (x - cx) * ty
        return
    for jj in range(M + 1):
        out[b, o0 + jj] = preview_point(RX, RY, RTX, RTY, off, n, ds, s, u, jj * dtau,
                                        cx, cy, tx, ty)


@njit(parallel=True, **_JIT)
def preview_profile_many(RX, RY, RTX, RTY, off, n, ds, s, u, dtau, M, out):
    """out[k, j] = P_k(j * dtau) for j = 0..M, with the frame at station s[k] and speed u[k]."""
    for k in prange(s.shape[0]):
        cx, cy, tx, ty = road_frame(RX, RY, RTX, RTY, off, n, ds, s[k])
        preview_row(RX, RY, RTX, RTY, off, n, ds, s[k], u[k], dtau, M, cx, cy, tx, ty, out, k, 0)


# --------------------------------------------------------------------------------------------
# vehicle: linear 2-DOF single track, exact discretisation of (v, r) for a held input
# --------------------------------------------------------------------------------------------
@njit(**_INLINE)
def vehicle_A(p, u):
    """(a11, a12, a21, a22, b1, b2) of the packed car p at speed u (:func:`linear.state_matrix`)."""
    return _state_matrix(p[VEH_M], p[VEH_IZ], p[VEH_A], p[VEH_B], p[VEH_K1], p[VEH_K2],
                         p[VEH_I], u)


@njit(**_INLINE)
def lateral_accel(p, v, r, dsw, u):
    """a_y = v' + u r of the 2-DOF model for state (v, r), steering-wheel angle dsw, speed u."""
    return _lateral_accel(p[VEH_M], p[VEH_A], p[VEH_B], p[VEH_K1], p[VEH_K2], p[VEH_I], v, r,
                          dsw, u)


@njit(**_INLINE)
def expm_phi1_taylor(a11, a12, a21, a22, h):
    """exp(A h) and phi1(A h) = sum (A h)^k / (k+1)! for a 2x2 A, by scaled Taylor series."""
    m11 = a11 * h
    m12 = a12 * h
    m21 = a21 * h
    m22 = a22 * h
    nrm = max(abs(m11) + abs(m12), abs(m21) + abs(m22))
    sq = 0
    while nrm > 0.5:
        nrm *= 0.5
        sq += 1
    sc = 0.5 ** sq
    m11 *= sc
    m12 *= sc
    m21 *= sc
    m22 *= sc
    e11 = 1.0
    e12 = 0.0
    e21 = 0.0
    e22 = 1.0
    f11 = 1.0
    f12 = 0.0
    f21 = 0.0
    f22 = 1.0
    t11 = 1.0
    t12 = 0.0
    t21 = 0.0
    t22 = 1.0
    for k in range(1, 40):
        n11 = (t11 * m11 + t12 * m21) / k
        n12 = (t11 * m12 + t12 * m22) / k
        n21 = (t21 * m11 + t22 * m21) / k
        n22 = (t21 * m12 + t22 * m22) / k
        t11 = n11
        t12 = n12
        t21 = n21
        t22 = n22
        e11 += t11
        e12 += t12
        e21 += t21
        e22 += t22
        kk = k + 1.0
        f11 += t11 / kk
        f12 += t12 / kk
        f21 += t21 / kk
        f22 += t22 / kk
        if max(abs(t11), abs(t12), abs(t21), abs(t22)) < 1e-18:
            break
    for _ in range(sq):
        # phi1(2M) = (phi1(M) + exp(M) phi1(M)) / 2 ; exp(2M) = exp(M)^2
        g11 = 0.5 * (f11 + e11 * f11 + e12 * f21)
        g12 = 0.5 * (f12 + e11 * f12 + e12 * f22)
        g21 = 0.5 * (f21 + e21 * f11 + e22 * f21)
        g22 = 0.5 * (f22 + e21 * f12 + e22 * f22)
        f11 = g11
        f12 = g12
        f21 = g21
        f22 = g22
        n11 = e11 * e11 + e12 * e21
        n12 = e11 * e12 + e12 * e22
        n21 = e21 * e11 + e22 * e21
        n22 = e21 * e12 + e22 * e22
        e11 = n11
        e12 = n12
        e21 = n21
        e22 = n22
    return e11, e12, e21, e22, f11, f12, f21, f22


@njit(**_INLINE)
def expm_phi1_2x2(a11, a12, a21, a22, h):
    """exp(A h) and phi1(A h) = (1/h) int_0^h exp(A t) dt for a 2x2 A, in closed form.

    With mu = tr/2, disc = (eigenvalue gap / 2)^2 and C, S the cosh/sinh (or cos/sin) pair of
    the eigenvalue gap (Cayley-Hamilton), exp(A h) = e^{mu h} [C I + S (A - mu I)] and the
    integral is P I + Q (A - mu I), written with expm1 and half-angle forms so that nothing
    cancels badly (<= 4e-15 relative to scipy.linalg.expm for every car of vehicle_variants()
    from 1 to 60 m/s at h = dt/2). A nearly singular A (an oversteering car at its critical
    speed) falls back to the Taylor series. About 3x faster than the series.
    """
    mu = 0.5 * (a11 + a22)
    dl = 0.5 * (a11 - a22)
    disc = dl * dl + a12 * a21
    det = a11 * a22 - a12 * a21
    if abs(det) * h * h < 1e-4:
        return expm_phi1_taylor(a11, a12, a21, a22, h)
    z = disc * h * h
    if z > 1e-8:
        w = math.sqrt(disc)
        sh = math.sinh(0.5 * w * h)
        cm1 = 2.0 * sh * sh
        S = math.sinh(w * h) / w
    elif z < -1e-8:
        w = math.sqrt(-disc)
        sn = math.sin(0.5 * w * h)
        cm1 = -2.0 * sn * sn
        S = math.sin(w * h) / w
    else:
        cm1 = 0.5 * z * (1.0 + z / 12.0)
        S = h * (1.0 + z / 6.0 * (1.0 + z / 20.0))
    C = 1.0 + cm1
    em1 = math.expm1(mu * h)
    em = 1.0 + em1
    Am = em1 * C + cm1  # e^{mu h} C - 1
    Bm = em * S  # e^{mu h} S
    P = (mu * Am - disc * Bm) / det  # int_0^h e^{mu t} C(t) dt
    Q = (mu * Bm - Am) / det  # int_0^h e^{mu t} S(t) dt
    return (em * (C + S * dl), em * S * a12, em * S * a21, em * (C - S * dl),
            (P + Q * dl) / h, Q * a12 / h, Q * a21 / h, (P - Q * dl) / h)


@njit(**_INLINE)
def half_step_map(p, um, dt):
    """Exact half-step (dt/2) map of (v, r) at speed um: x' = E x + G dsw. Returns (E, G) flat."""
    a11, a12, a21, a22, b1, b2 = vehicle_A(p, um)
    h = 0.5 * dt
    e11, e12, e21, e22, f11, f12, f21, f22 = expm_phi1_2x2(a11, a12, a21, a22, h)
    g1 = h * (f11 * b1 + f12 * b2)
    g2 = h * (f21 * b1 + f22 * b2)
    return e11, e12, e21, e22, g1, g2


@njit(**_INLINE)
def _cos_sin_small(x):
    """(cos x, sin x) for |x| < 0.05 by their Taylor series (remainder < 3e-20)."""
    x2 = x * x
    c = 1.0 + x2 * (-0.5 + x2 * (1.0 / 24.0 + x2 * (-1.0 / 720.0 + x2 * (1.0 / 40320.0))))
    s = x * (1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0
                                                                 + x2 * (1.0 / 362880.0)))))
    return c, s


@njit(**_INLINE)
def vehicle_advance(E, X, Y, psi, cpsi, spsi, v, r, dsw, u0, u1, dt):
    """Advance the vehicle by dt with dsw held; E = half_step_map(p, (u0+u1)/2, dt).

    (v, r) are exact for the held input at the mid-step speed; psi, X, Y are integrated with
    Simpson's rule on the exact mid-step and end states. (cos psi, sin psi) are carried along
    and rotated by each step's heading change, so they agree with cos(psi), sin(psi) to
    rounding (~1e-14 after 1e5 steps). Returns (X, Y, psi, cos psi, sin psi, v, r).
    """
    e11, e12, e21, e22, g1, g2 = E
    vm = e11 * v + e12 * r + g1 * dsw
    rm = e21 * v + e22 * r + g2 * dsw
    v1 = e11 * vm + e12 * rm + g1 * dsw
    r1 = e21 * vm + e22 * rm + g2 * dsw
    dm = dt * (5.0 * r + 8.0 * rm - r1) / 24.0
    d1 = dt * (r + 4.0 * rm + r1) / 6.0
    psim = psi + dm
    psi1 = psi + d1
    um = 0.5 * (u0 + u1)
    if abs(d1) < 0.05 and abs(dm) < 0.05:
        # rotate (cos psi, sin psi) by the step's small heading change instead of calling
        # cos/sin four times; the series are exact to rounding for |d| < 0.05 rad
        ca, sa = _cos_sin_small(dm)
        cm = cpsi * ca - spsi * sa
        sm = spsi * ca + cpsi * sa
        ca, sa = _cos_sin_small(d1)
        c1 = cpsi * ca - spsi * sa
        s1 = spsi * ca + cpsi * sa
        f = 1.5 - 0.5 * (c1 * c1 + s1 * s1)  # first-order renormalisation: no norm drift
        c1 *= f
        s1 *= f
    else:
        cm = math.cos(psim)
        sm = math.sin(psim)
        c1 = math.cos(psi1)
        s1 = math.sin(psi1)
    xd0 = u0 * cpsi - v * spsi
    yd0 = u0 * spsi + v * cpsi
    xdm = um * cm - vm * sm
    ydm = um * sm + vm * cm
    xd1 = u1 * c1 - v1 * s1
    yd1 = u1 * s1 + v1 * c1
    X1 = X + dt * (xd0 + 4.0 * xdm + xd1) / 6.0
    Y1 = Y + dt * (yd0 + 4.0 * ydm + yd1) / 6.0
    return X1, Y1, psi1, c1, s1, v1, r1


@njit(**_NO_NRT)
def speed_map_row(g, VP, U, dt, out):
    """Row g of :func:`speed_maps`."""
    N = out.shape[1]
    um_last = -1.0
    E = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    vp = packed_tuple(VP[g])
    for k in range(N):
        um = 0.5 * (U[g, k] + U[g, k + 1])
        if um != um_last:
            E = half_step_map(vp, um, dt)
            um_last = um
        for j in range(6):
            out[g, k, j] = E[j]


@njit(parallel=True, **_JIT)
def speed_maps_parallel(VP, U, dt, out):
    for g in prange(out.shape[0]):
        speed_map_row(g, VP, U, dt, out)


@njit(**_NO_NRT)
def speed_maps_serial(VP, U, dt, out):
    for g in range(out.shape[0]):
        speed_map_row(g, VP, U, dt, out)


def speed_maps(VP: np.ndarray, U: np.ndarray, dt: float, out: np.ndarray) -> None:
    """out[g, k] = half_step_map(VP[g], (U[g, k] + U[g, k+1]) / 2, dt) for k = 0..N-1.

    Episodes that share a car and a speed series share these maps (the closed-loop kernel takes
    an index into them), so the matrix exponential is computed once per group, not per episode.
    """
    G, N = out.shape[0], out.shape[1]
    launch(speed_maps_serial, speed_maps_parallel, G * N * SPEED_MAP_COST, G, VP, U, dt, out)


@njit(parallel=True, **_JIT)
def open_loop_kernel(P, DSW, U, X0, dt, OX, OY, OPSI, OV, OR, OAY):
    """Batched open-loop integration: steering DSW[b, k] held on [t_k, t_k+1); U has N+1 columns.

    X0[b] = (X, Y, psi, v, r) at t_0. Outputs hold the state at t_k (k = 0..N) and a_y at t_k
    with DSW[b, k] (the last a_y uses DSW[b, N-1]).
    """
    B, N = DSW.shape
    for b in prange(B):
        p = P[b]
        X = X0[b, 0]
        Y = X0[b, 1]
        psi = X0[b, 2]
        v = X0[b, 3]
        r = X0[b, 4]
        c = math.cos(psi)
        s = math.sin(psi)
        um_last = -1.0
        E = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        for k in range(N + 1):
            OX[b, k] = X
            OY[b, k] = Y
            OPSI[b, k] = psi
            OV[b, k] = v
            OR[b, k] = r
            kk = k if k < N else N - 1
            OAY[b, k] = lateral_accel(p, v, r, DSW[b, kk], U[b, k])
            if k == N:
                break
            um = 0.5 * (U[b, k] + U[b, k + 1])
            if um != um_last:
                E = half_step_map(p, um, dt)
                um_last = um
            X, Y, psi, c, s, v, r = vehicle_advance(E, X, Y, psi, c, s, v, r, DSW[b, k],
                                                    U[b, k], U[b, k + 1], dt)


# --------------------------------------------------------------------------------------------
# driver: the paper's neural preview-follower (eq. 3, 4) and the eq. 2 correction form
# --------------------------------------------------------------------------------------------
@njit(**_INLINE)
def driver_gains(Tp, Th, td, G, T1, Ty1):
    """(K0, w4 = K0 - Tp^2/2, output gain 1/(K0 G_ay)) of the neural preview-follower."""
    K0 = Tp * Tp * Tp / (6.0 * tq1(Th, td, T1, Ty1))
    return K0, K0 - 0.5 * Tp * Tp, 1.0 / (K0 * G)


@njit(**_INLINE)
def driver_vehicle_coeffs(dp, pv, u):
    """(G_ay, T1, Ty1) of the driver's internal model pv at max(u, u_min)."""
    ud = u if u > dp[DRV_UMIN] else dp[DRV_UMIN]
    G, T1, _T2, Ty1, _Ty2 = tf_coefficients_packed(pv, ud)
    return G, T1, Ty1


@njit(**_INLINE)
def neural_from_gains(Tp, w4, gain, fp, y, ydot, yddot):
    """Eq. 3 with the gains of :func:`driver_gains`: (f_p − y − T_p ẏ + w4 ÿ) · gain."""
    return (fp - y - Tp * ydot + w4 * yddot) * gain


@njit(**_INLINE)
def neural_command(Tp, Th, td, G, T1, Ty1, fp, y, ydot, yddot):
    """Eq. 3: c = (f_p − y − T_p ẏ + (K0 − T_p²/2) ÿ) / (K0 G_ay) [rad, steering wheel]."""
    _K0, w4, gain = driver_gains(Tp, Th, td, G, T1, Ty1)
    return neural_from_gains(Tp, w4, gain, fp, y, ydot, yddot)


@njit(**_INLINE)
def correction_from_tc(Tp, Tc, G, fp, y, ydot, ystar_prev, dt):
    """Eq. 2 with T_c of :func:`correction_time`; returns (c, ÿ*)."""
    ystar = 2.0 * (fp - y - Tp * ydot) / (Tp * Tp)
    if ystar_prev != ystar_prev:
        ystar_prev = ystar
    return (ystar + Tc * (ystar - ystar_prev) / dt) / G, ystar


@njit(**_INLINE)
def correction_command(Tp, Th, td, blend, G, T1, Ty1, fp, y, ydot, ystar_prev, dt):
    """Eq. 2: c = (ÿ* + T_c dÿ*/dt) / G_ay with a backward difference; returns (c, ÿ*).

    ``ystar_prev`` NaN means "no previous sample" (no derivative kick at k = 0).
    """
    Tc = correction_time(Tp, Th, td, T1, Ty1, blend)
    return correction_from_tc(Tp, Tc, G, fp, y, ydot, ystar_prev, dt)


@njit(**_INLINE)
def driver_terms(dp, pv, u):
    """The speed-dependent terms of the command of driver dp (model pv) at speed u.

    Returns (G_ay, w4, gain, T_c): everything :func:`driver_command` derives from u, so that a
    loop can keep them while u (and the driver) stay the same — bit for bit the same command.
    """
    G, T1, Ty1 = driver_vehicle_coeffs(dp, pv, u)
    Tp, Th, td = dp[DRV_TP], dp[DRV_TH], dp[DRV_TD]
    _K0, w4, gain = driver_gains(Tp, Th, td, G, T1, Ty1)
    return G, w4, gain, correction_time(Tp, Th, td, T1, Ty1, dp[DRV_BLEND])


@njit(**_INLINE)
def command_from_terms(dp, G, w4, gain, Tc, fp, y, ydot, yddot, ystar_prev, dt):
    """:func:`driver_command` from the terms of :func:`driver_terms`; returns (c, ystar)."""
    if dp[DRV_FORM] == FORM_NEURAL:
        return neural_from_gains(dp[DRV_TP], w4, gain, fp, y, ydot, yddot), 0.0
    return correction_from_tc(dp[DRV_TP], Tc, G, fp, y, ydot, ystar_prev, dt)


@njit(**_INLINE)
def driver_command(dp, pv, fp, y, ydot, yddot, u, ystar_prev, dt):
    """Step 2 of DESIGN.md §3.3: command c_k [rad, steering wheel].

    dp: packed driver params, pv: the driver's internal vehicle model. Returns (c, ystar) where
    ystar is the correction form's desired lateral acceleration (0 for the neural form).
    """
    G, T1, Ty1 = driver_vehicle_coeffs(dp, pv, u)
    if dp[DRV_FORM] == FORM_NEURAL:
        return neural_command(dp[DRV_TP], dp[DRV_TH], dp[DRV_TD], G, T1, Ty1, fp, y, ydot,
                              yddot), 0.0
    return correction_command(dp[DRV_TP], dp[DRV_TH], dp[DRV_TD], dp[DRV_BLEND], G, T1, Ty1,
                              fp, y, ydot, ystar_prev, dt)


@njit(**_INLINE)
def delayed_command(hist, k, d):
    """Step 3: c(t_k - t_d) by Catmull-Rom over the history (c_j = 0 for j < 0); d = td/dt >= 2."""
    q = k - d
    j = math.floor(q)
    t = q - j
    c0 = hist[j - 1] if j - 1 >= 0 else 0.0
    c1 = hist[j] if j >= 0 else 0.0
    c2 = hist[j + 1] if j + 1 >= 0 else 0.0
    c3 = hist[j + 2] if j + 2 >= 0 else 0.0
    return catmull_rom(c0, c1, c2, c3, t)


# --------------------------------------------------------------------------------------------
# loop glue: the steps every closed loop shares (closed_loop_kernel, the env step kernels, the
# preview-follower acting from observations, the highway-env adapter)
# --------------------------------------------------------------------------------------------
@njit(**_INLINE)
def initial_pose(RX, RY, RTX, RTY, off, n, ds, s0, y0, heading0):
    """(X, Y, ψ, cos ψ, sin ψ) on the road at station s0, offset y0, heading error heading0."""
    cx, cy, tx, ty = road_frame(RX, RY, RTX, RTY, off, n, ds, s0)
    psi = math.atan2(ty, tx) + heading0
    return cx - y0 * ty, cy + y0 * tx, psi, math.cos(psi), math.sin(psi)


@njit(**_INLINE)
def heading_terms(c, sn, tx, ty):
    """(cos, sin) of the heading error ψ − ψ_r from (cos ψ, sin ψ) and the road's unit tangent.

    The sensed lateral velocity is ẏ = u sin(ψ − ψ_r) + v cos(ψ − ψ_r) (DESIGN.md §3.3).
    """
    return c * tx + sn * ty, sn * tx - c * ty


@njit(**_INLINE)
def heading_error(c, sn, tx, ty):
    """ψ − ψ_r [rad], wrapped to (−π, π]."""
    ch, sh = heading_terms(c, sn, tx, ty)
    return math.atan2(sh, ch)


@njit(**_INLINE)
def section_at(RSEC, off, n, ds, s):
    """Section code at station s: that of the knot at or below s (clamped to the table)."""
    ki = int(s / ds)
    if ki < 0:
        ki = 0
    elif ki > n - 1:
        ki = n - 1
    return RSEC[np.uint64(off + ki)]


@njit(**_INLINE)
def next_station(RK, off, n, ds, s, lat, X, Y, Xn, Yn, tx, ty):
    """Projection guess after a step from (X, Y) to (Xn, Yn): s plus the along-track motion."""
    den = 1.0 - road_curvature(RK, off, n, ds, s) * lat
    if den < 0.2:
        den = 0.2
    return s + ((Xn - X) * tx + (Yn - Y) * ty) / den


@njit(**_INLINE)
def driver_lag(dp, dt):
    """(α, d): the exact lag factor e^{−dt/T_h} and the delay t_d/dt in steps of driver dp."""
    return math.exp(-dt / dp[DRV_TH]), dp[DRV_TD] / dt


@njit(**_INLINE)
def driver_step(dp, pv, fp, y, ydot, yddot, u, ystar_prev, hist, k, delta, alpha, d, z, dt):
    """Steps 2-5 of DESIGN.md §3.3 at step k: decide, delay, lag, disturbance.

    Stores the command c_k in hist[k]; ``delta`` is the lag state before the step, (α, d) from
    :func:`driver_lag`, z the step's standard normal. Returns (δ_sw, lag state δ after the
    step, disturbance n_k, ÿ* of the correction form).
    """
    ck, ystar = driver_command(dp, pv, fp, y, ydot, yddot, u, ystar_prev, dt)
    dsw, delta, noise = delay_lag_noise(dp, ck, hist, k, delta, alpha, d, z)
    return dsw, delta, noise, ystar


@njit(**_INLINE)
def delay_lag_noise(dp, ck, hist, k, delta, alpha, d, z):
    """Steps 3-5 for the command ck at step k (stored in hist[k]): (δ_sw, δ, n_k)."""
    hist[k] = ck
    delta = alpha * delta + (1.0 - alpha) * delayed_command(hist, k, d)
    noise = dp[DRV_NOISE] * z
    return delta + noise, delta, noise


# --------------------------------------------------------------------------------------------
# closed loop
# --------------------------------------------------------------------------------------------
@njit(**_INLINE)
def _cl_views(b, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z, OS, OY, OYD, OYDD, ODSW, ODCMD,
              ONOISE, OX, OYY, OPSI, OV, OR, OSEC):
    """Episode b's constants and rows (1-D views: one base pointer per array in the loop):
    (table offset, knots, ds, car, driver-vehicle, driver per kind 0 and 1, speeds, normals,
    vehicle maps, the 13 output rows)."""
    return (ROFF[b], RN[b], RDS[b], packed_tuple(VP[b]), packed_tuple(DVP[b]),
            packed_tuple(DP[b, 0]), packed_tuple(DP[b, 1]), U[b], Z[b], EMAP[EIDX[b]],
            (OS[b], OY[b], OYD[b], OYDD[b], ODSW[b], ODCMD[b], ONOISE[b], OX[b], OYY[b], OPSI[b],
             OV[b], OR[b], OSEC[b]))


@njit(**_INLINE)
def _cl_begin(ep, lag, RX, RY, RTX, RTY, INIT, b, dt):
    """Initial state of episode b (views ``ep``) and its (α, d) of both kinds in ``lag``.

    The state is (s, X, Y, ψ, cos ψ, sin ψ, v, r, lag state δ, the previous step's δ_sw and
    ÿ*, the speed and section kind the driver terms belong to, the terms G, w4, gain, T_c).
    """
    # (α, d) of both kinds in memory: held in registers and selected by the section kind,
    # LLVM folds the two exp() into one call per step, or redoes t_d/dt every step
    lag[0], lag[1] = driver_lag(ep[5], dt)
    lag[2], lag[3] = driver_lag(ep[6], dt)
    # on the road at s0, offset y0, heading error heading0, v = r = 0
    s = INIT[b, 0]
    X, Y, psi, c, sn = initial_pose(RX, RY, RTX, RTY, ep[0], ep[1], ep[2], s, INIT[b, 1],
                                    INIT[b, 2])
    # the driver's speed-dependent terms are recomputed only when u or the section kind change
    return (s, X, Y, psi, c, sn, 0.0, 0.0, 0.0, 0.0, np.nan, -1.0, np.int8(-1), 0.0, 0.0, 0.0,
            0.0)  # int8: the type of a section code (one compiled signature of _cl_run)


@njit(**_INLINE)
def _cl_project(st, ep, RX, RY, RTX, RTY, RK):
    """Step 1's projection of the car of state ``st`` onto its road: (s, y, tx, ty, cx, cy)."""
    return project(RX, RY, RTX, RTY, RK, ep[0], ep[1], ep[2], st[1], st[2], st[0])


@njit(**_INLINE)
def _cl_step(k, st, ep, hist, lag, RX, RY, RTX, RTY, RK, RSEC, dt, dtau, max_offset, max_ay,
             cos_max_he):
    """Step k of an episode from state ``st`` (:func:`_cl_begin`), DESIGN.md §3.3 steps 1-6:
    writes the outputs at k and returns (the state after the step, whether the episode goes
    on; False = it freezes at k). In three parts, so that :func:`closed_loop_pair` can
    interleave two episodes part by part."""
    d = _cl_decide(k, st, _cl_project(st, ep, RX, RY, RTX, RTY, RK), ep, hist, lag, RX, RY,
                   RTX, RTY, RSEC, dt, dtau, max_offset, max_ay, cos_max_he)
    return _cl_advance(k, d, ep, RK, dt)


@njit(**_INLINE)
def _cl_decide(k, st, proj, ep, hist, lag, RX, RY, RTX, RTY, RSEC, dt, dtau, max_offset,
               max_ay, cos_max_he):
    """Steps 1-5 after the projection ``proj`` (:func:`_cl_project`): sense, decide, delay,
    lag, disturbance; writes the outputs at k. Returns (state with the new s and driver
    state, δ_sw, y, tx, ty, whether the car is inside the limits)."""
    s, X, Y, psi, c, sn, v, r, delta, dsw_prev, ystar_prev, u_terms, sec_terms, G, w4, gain, \
        Tc = st
    off, n, ds, vp, dvp, dp0, dp1, u_b, z_b, _, out = ep
    os_, oy, oyd, oydd, odsw, odcmd, onoise, ox, oyy, opsi, ov, orr, osec = out
    u = u_b[k]
    # 1. sense
    s, lat, tx, ty, cx, cy = proj
    cos_he, sin_he = heading_terms(c, sn, tx, ty)
    ydot = u * sin_he + v * cos_he
    yddot = lateral_accel(vp, v, r, dsw_prev, u)
    sec = section_at(RSEC, off, n, ds, s)
    dp = dp0 if sec == 0 else dp1
    # 2. decide, 3. delay, 4. lag, 5. disturbance
    fp = preview_fp(RX, RY, RTX, RTY, off, n, ds, s, u, dp[DRV_TP], dtau, cx, cy, tx, ty)
    if u != u_terms or sec != sec_terms:
        G, w4, gain, Tc = driver_terms(dp, dvp, u)
        u_terms = u
        sec_terms = sec
    ck, ystar_prev = command_from_terms(dp, G, w4, gain, Tc, fp, lat, ydot, yddot,
                                        ystar_prev, dt)
    kl = np.uint64(2 * sec)
    dsw, delta, noise = delay_lag_noise(dp, ck, hist, k, delta, lag[kl], lag[kl + _U1],
                                        z_b[k])
    os_[k] = s
    oy[k] = lat
    oyd[k] = ydot
    oydd[k] = yddot
    odsw[k] = dsw
    odcmd[k] = delta
    onoise[k] = noise
    ox[k] = X
    oyy[k] = Y
    opsi[k] = psi
    ov[k] = v
    orr[k] = r
    osec[k] = sec
    inside = not (abs(lat) > max_offset or abs(yddot) > max_ay or cos_he < cos_max_he)
    return ((s, X, Y, psi, c, sn, v, r, delta, dsw_prev, ystar_prev, u_terms, sec_terms, G, w4,
             gain, Tc), dsw, lat, tx, ty, inside)


@njit(**_INLINE)
def _cl_advance(k, decided, ep, RK, dt):
    """Step 6 after :func:`_cl_decide`: advance the vehicle with δ_sw held and guess the next
    station. Returns (the state at k + 1, whether the episode goes on)."""
    st, dsw, lat, tx, ty, go_on = decided
    if not go_on:
        return st, False
    s, X, Y, psi, c, sn, v, r, delta, dsw_prev, ystar_prev, u_terms, sec_terms, G, w4, gain, \
        Tc = st
    off, n, ds = ep[0], ep[1], ep[2]
    u_b, emap = ep[7], ep[9]
    E = (emap[k, 0], emap[k, 1], emap[k, 2], emap[k, 3], emap[k, 4], emap[k, 5])
    Xn, Yn, psin, cn, snn, vn, rn = vehicle_advance(E, X, Y, psi, c, sn, v, r, dsw, u_b[k],
                                                    u_b[k + 1], dt)
    go_on = (math.isfinite(Xn) and math.isfinite(Yn) and math.isfinite(psin)
             and math.isfinite(vn) and math.isfinite(rn) and math.isfinite(delta))
    if go_on:
        s = next_station(RK, off, n, ds, s, lat, X, Y, Xn, Yn, tx, ty)
        X, Y, psi, c, sn, v, r = Xn, Yn, psin, cn, snn, vn, rn
        dsw_prev = dsw
    return (s, X, Y, psi, c, sn, v, r, delta, dsw_prev, ystar_prev, u_terms, sec_terms, G, w4,
            gain, Tc), go_on


@njit(**_NO_NRT)
def _cl_run(k0, st, ep, hist, lag, RX, RY, RTX, RTY, RK, RSEC, dt, dtau, max_offset, max_ay,
            cos_max_he):
    """Steps k0..N-1 of one episode from state ``st``; the step it froze at, or -1.

    A function of its own, not inlined: :func:`closed_loop_episode` and both episodes of
    :func:`closed_loop_pair` call the one compiled loop (inlining it three times made the
    serial kernels' first compile take a minute)."""
    for k in range(k0, ep[8].shape[0]):
        st, go_on = _cl_step(k, st, ep, hist, lag, RX, RY, RTX, RTY, RK, RSEC, dt, dtau,
                             max_offset, max_ay, cos_max_he)
        if not go_on:
            return k
    return -1


@njit(**_INLINE)
def _cl_freeze(frozen, b, ep, ODIV):
    """Record the frozen step of episode b and hold its outputs at their value there."""
    ODIV[b] = frozen
    if frozen < 0:
        return
    os_, oy, oyd, oydd, odsw, odcmd, onoise, ox, oyy, opsi, ov, orr, osec = ep[10]
    for k in range(frozen + 1, os_.shape[0]):
        os_[k] = os_[frozen]
        oy[k] = oy[frozen]
        oyd[k] = oyd[frozen]
        oydd[k] = oydd[frozen]
        odsw[k] = odsw[frozen]
        odcmd[k] = odcmd[frozen]
        onoise[k] = onoise[frozen]
        ox[k] = ox[frozen]
        oyy[k] = oyy[frozen]
        opsi[k] = opsi[frozen]
        ov[k] = ov[frozen]
        orr[k] = orr[frozen]
        osec[k] = osec[frozen]


@njit(**_NO_NRT)
def closed_loop_episode(b, hist, lag, RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U,
                        EMAP, EIDX, Z, INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY,
                        OYD, OYDD, ODSW, ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV):
    """Episode b of :func:`closed_loop_kernel`, with workspaces ``hist`` (N commands, zeroed)
    and ``lag`` (4). Compiled without reference counting (:data:`_NO_NRT`)."""
    ep = _cl_views(b, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z, OS, OY, OYD, OYDD, ODSW,
                   ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC)
    st = _cl_begin(ep, lag, RX, RY, RTX, RTY, INIT, b, dt)
    # np.int64(0), not 0: a literal would compile _cl_run a second time
    frozen = _cl_run(np.int64(0), st, ep, hist, lag, RX, RY, RTX, RTY, RK, RSEC, dt, dtau,
                     max_offset, max_ay, cos_max_he)
    _cl_freeze(frozen, b, ep, ODIV)


@njit(**_NO_NRT)
def closed_loop_pair(b, hist, lag, RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U,
                     EMAP, EIDX, Z, INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD,
                     OYDD, ODSW, ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV):
    """Episodes b and b+1 of :func:`closed_loop_kernel` advanced in step, with workspaces
    ``hist`` (2 × N commands, zeroed) and ``lag`` (8).

    A step of one episode is one long chain of dependent operations (the projection's Newton
    iterations, the driver's divisions, the vehicle step), which a core runs latency-bound.
    Here the three parts of a step (:func:`_cl_project`, :func:`_cl_decide`,
    :func:`_cl_advance`) of the two episodes alternate, so each block holds two independent
    chains the core overlaps: 1.28x per core (docs/design-notes.md, "simulate: two episodes per
    loop"; four episodes gained nothing more). Each episode's operations are those of
    :func:`closed_loop_episode` in the same order, so the results are the same bits. When
    one episode freezes the other runs on alone (:func:`_cl_run`).
    """
    h0 = hist[0]
    h1 = hist[1]
    l0 = lag[0]
    l1 = lag[1]
    e0 = _cl_views(b, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z, OS, OY, OYD, OYDD, ODSW,
                   ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC)
    e1 = _cl_views(b + 1, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z, OS, OY, OYD, OYDD, ODSW,
                   ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC)
    s0 = _cl_begin(e0, l0, RX, RY, RTX, RTY, INIT, b, dt)
    s1 = _cl_begin(e1, l1, RX, RY, RTX, RTY, INIT, b + 1, dt)
    N = Z.shape[1]
    f0 = f1 = -1
    for k in range(N):
        p0 = _cl_project(s0, e0, RX, RY, RTX, RTY, RK)
        p1 = _cl_project(s1, e1, RX, RY, RTX, RTY, RK)
        d0 = _cl_decide(k, s0, p0, e0, h0, l0, RX, RY, RTX, RTY, RSEC, dt, dtau, max_offset,
                        max_ay, cos_max_he)
        d1 = _cl_decide(k, s1, p1, e1, h1, l1, RX, RY, RTX, RTY, RSEC, dt, dtau, max_offset,
                        max_ay, cos_max_he)
        s0, go0 = _cl_advance(k, d0, e0, RK, dt)
        s1, go1 = _cl_advance(k, d1, e1, RK, dt)
        if not (go0 and go1):
            # one froze at k: the other goes on alone
            if go0:
                f1 = k
                f0 = _cl_run(k + 1, s0, e0, h0, l0, RX, RY, RTX, RTY, RK, RSEC, dt, dtau,
                             max_offset, max_ay, cos_max_he)
            elif go1:
                f0 = k
                f1 = _cl_run(k + 1, s1, e1, h1, l1, RX, RY, RTX, RTY, RK, RSEC, dt, dtau,
                             max_offset, max_ay, cos_max_he)
            else:
                f0 = f1 = k
            break
    _cl_freeze(f0, b, e0, ODIV)
    _cl_freeze(f1, b + 1, e1, ODIV)


@njit(parallel=True, **_JIT)
def closed_loop_parallel(RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z,
                         INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD, OYDD, ODSW,
                         ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV):
    """:func:`closed_loop_kernel` as a numba parallel loop over pairs of episodes."""
    B, N = Z.shape
    for i in prange((B + 1) // 2):
        b = 2 * i
        if b + 1 < B:
            closed_loop_pair(b, np.zeros((2, N)), np.empty((2, 4)),
                             RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP,
                             EIDX, Z, INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY,
                             OYD, OYDD, ODSW, ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV)
        else:
            closed_loop_episode(b, np.zeros(N), np.empty(4),
                                RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP,
                                EIDX, Z, INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY,
                                OYD, OYDD, ODSW, ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC,
                                ODIV)


@njit(**_JIT)
def closed_loop_serial(RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z,
                       INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD, OYDD, ODSW,
                       ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV):
    """:func:`closed_loop_kernel` in the calling thread: no parallel region on any layer."""
    B, N = Z.shape
    hist = np.empty((2, N))
    lag = np.empty((2, 4))
    for b in range(0, B - 1, 2):
        hist[:] = 0.0
        closed_loop_pair(b, hist, lag,
                         RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP,
                         EIDX, Z, INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD,
                         OYDD, ODSW, ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV)
    if B % 2:
        hist[0] = 0.0
        closed_loop_episode(B - 1, hist[0], lag[0],
                            RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP,
                            EIDX, Z, INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD,
                            OYDD, ODSW, ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV)


def closed_loop_kernel(RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z,
                       INIT, dt, dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD, OYDD, ODSW,
                       ODCMD, ONOISE, OX, OYY, OPSI, OV, OR, OSEC, ODIV) -> None:
    """Closed-loop episodes, one per row b, following DESIGN.md §3.3 steps 1-6.

    U[b] has N+1 speeds (t_0..t_N); EMAP[EIDX[b]] the vehicle's per-step maps (speed_maps);
    Z[b] the N standard normals of the driver's disturbance (overwritten by the noise n_k when
    ONOISE is Z);
    INIT[b] = (s0, y0, heading0). DP[b, kind] are the driver parameters on sections of each kind
    (equal rows for a single driver); the kind at s_k selects them at step k, while the command
    history and the lag state carry over. Outputs are (B, N); ODIV[b] = first frozen step or -1.
    An episode diverges when |y| > max_offset, |a_y| > max_ay, the heading error exceeds
    arccos(cos_max_he), or the state becomes non-finite.
    """
    B, N = Z.shape
    launch(closed_loop_serial, closed_loop_parallel, B * N, B,
           RX, RY, RTX, RTY, RK, RSEC, ROFF, RN, RDS, VP, DVP, DP, U, EMAP, EIDX, Z, INIT, dt,
           dtau, max_offset, max_ay, cos_max_he, OS, OY, OYD, OYDD, ODSW, ODCMD, ONOISE, OX, OYY,
           OPSI, OV, OR, OSEC, ODIV)


@njit(parallel=True, **_JIT)
def road_eval_many(RX, RY, RTX, RTY, off, n, ds, s, out):
    """out[:, k] = (x, y, tx, ty) at station s[k] (tangent unnormalised, as road_eval)."""
    for k in prange(s.shape[0]):
        x, y, tx, ty = road_eval(RX, RY, RTX, RTY, off, n, ds, s[k])
        out[0, k] = x
        out[1, k] = y
        out[2, k] = tx
        out[3, k] = ty
