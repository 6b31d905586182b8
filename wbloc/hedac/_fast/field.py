"""Compiled twin of the per-tick work of :class:`wbloc.hedac.field.HeatField` (eqs. 7, 9, 2, 1, 3, 4-5).

:class:`FastField` advances a field by one tick: the coverage stamp
(:mod:`wbloc.hedac._fast.stamp`), the source's integral and the explicit heat
step with the source computed inside the stencil's pass (or, for the DCT
solver, the source as an array). Every kernel works on 3-D arrays; a 2-D grid
is viewed as (nx, ny, 1), whose singleton axis adds nothing to the stencil,
the footprint or the gradient. Results do not depend on the number of threads.
"""

from __future__ import annotations

import numba
import numpy as np

from wbloc.hedac._fast.grid import Padding
from wbloc.hedac._fast.stamp import add_footprints, add_footprints_serial
from wbloc.hedac._fast.threads import use_fork_safe_layer
from wbloc.hedac.grid import Grid

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


@numba.njit(inline="always")
def _residual_sq(p, c, inv_total):
    """max(e, 0)^2 of one cell, e = p - c / integral(c) (eqs. 9, 2, 3 before normalisation)."""
    e = p - c * inv_total
    return e * e if e > 0.0 else 0.0


@numba.njit(cache=True, nogil=True, parallel=True)
def _source(p, cov, inv_total, out):
    """out = max(p - cov * inv_total, 0)^2 (the DCT solver needs it as an array)."""
    nx = p.shape[0]
    for i in numba.prange(nx):
        ps, cs, os_ = p[i].ravel(), cov[i].ravel(), out[i].ravel()
        for m in range(ps.size):
            os_[m] = _residual_sq(ps[m], cs[m], inv_total)


#: Partial sums of a slab's source: cell k of a row goes to lane k % LANES, and the lanes are added in a fixed
#: tree at the end. The order is written out, not left to the compiler, so a sum has the same bits on every CPU
#: (a reassociated loop is vectorised to the CPU's vector width: AVX2 and AVX-512 then round differently).
LANES = 8


@_jit
def _source_slab_sum(p, cov, inv_total, box, p_uniform, i):
    """Sum of max(p - cov * inv_total, 0)^2 over slab i's cells in ``box`` (see _source_sum), in LANES lanes."""
    lanes = np.zeros(LANES)
    for j in range(box[2], box[3]):
        cr = cov[i, j, box[4]:box[5]]
        pr = p[i, j, box[4]:box[5]]
        n = cr.size
        whole = n - n % LANES
        for k in range(0, whole, LANES):
            for m in range(LANES):
                pk = p_uniform if p_uniform > 0.0 else pr[k + m]
                lanes[m] += _residual_sq(pk, cr[k + m], inv_total)
        for k in range(whole, n):
            pk = p_uniform if p_uniform > 0.0 else pr[k]
            lanes[k - whole] += _residual_sq(pk, cr[k], inv_total)
    return ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3])) + ((lanes[4] + lanes[5]) + (lanes[6] + lanes[7]))


@numba.njit(cache=True, nogil=True)
def _sum_in_order(values):
    """values[0] + values[1] + ... strictly in order (not reassociated: the same bits for every caller)."""
    total = 0.0
    for v in values:
        total += v
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def _source_sum(p, cov, inv_total, box, p_uniform):
    """Sum over cells of max(p - cov * inv_total, 0)^2.

    Only the cells of ``box`` = [i0, i1, j0, j1, k0, k1), which holds every
    cell where p > 0 (see support_box), are visited: elsewhere the term is 0.
    ``p_uniform`` > 0: p has this one value on the whole box (a uniform
    target) and the array is not read. Threads share the slabs along x and
    slab sums are added in order, so the result does not depend on their
    number, nor on the CPU (LANES); the lanes are a round-off difference from
    the reference's order.
    """
    partial = np.zeros(p.shape[0])
    for i in numba.prange(box[0], box[1]):
        partial[i] = _source_slab_sum(p, cov, inv_total, box, p_uniform, i)
    return _sum_in_order(partial)


@numba.njit(cache=True, nogil=True)
def _source_sum_serial(p, cov, inv_total, box, p_uniform):
    """:func:`_source_sum` on the calling thread alone (the same slab sums, added in the same order)."""
    partial = np.zeros(p.shape[0])
    for i in range(box[0], box[1]):
        partial[i] = _source_slab_sum(p, cov, inv_total, box, p_uniform, i)
    return _sum_in_order(partial)


@_jit
def support_box(p: np.ndarray) -> np.ndarray:
    """[i0, i1, j0, j1, k0, k1): the smallest box of cells holding every cell where p > 0 (3-D p); all 0
    if there is none. One pass over the cells (a target that changes is read every few ticks)."""
    nx, ny, nz = p.shape
    box = np.array([nx, 0, ny, 0, nz, 0], dtype=np.int64)
    for i in range(nx):
        for j in range(ny):
            row = p[i, j]
            first = -1
            for k in range(nz):
                if row[k] > 0.0:
                    first = k
                    break
            if first < 0:
                continue
            last = first
            for k in range(nz - 1, first, -1):
                if row[k] > 0.0:
                    last = k
                    break
            box[0], box[1] = min(box[0], i), max(box[1], i + 1)
            box[2], box[3] = min(box[2], j), max(box[3], j + 1)
            box[4], box[5] = min(box[4], first), max(box[5], last + 1)
    if box[1] == 0:
        box[:] = 0
    return box


def uniform_value(p: np.ndarray, box: np.ndarray) -> float:
    """The value of p if it is one positive constant on ``box`` (a uniform target), else 0."""
    inside = p[box[0]:box[1], box[2]:box[3], box[4]:box[5]]
    first = inside.flat[0] if inside.size else 0.0
    return float(first) if first > 0 and np.all(inside == first) else 0.0


@numba.njit(cache=True, nogil=True)
def _stencil_slab(xm, c, xp, out, coef):
    """out = c + coef * lap(c) on one x-slab (ny, nz), given the slabs before and after it.

    A call, not inlined: inlined into _diffuse's parallel loop, numba 0.68
    miscompiled the last cell of each row.
    """
    ny, nz = c.shape
    centre = 1.0 - 6.0 * coef
    for j in range(ny):
        jm = j - 1 if j > 0 else 0
        jp = j + 1 if j < ny - 1 else ny - 1
        cj, xmj, xpj, ymj, ypj, o = c[j], xm[j], xp[j], c[jm], c[jp], out[j]
        if nz == 1:
            o[0] = centre * cj[0] + coef * (xmj[0] + xpj[0] + ymj[0] + ypj[0] + 2.0 * cj[0])
            continue
        o[0] = centre * cj[0] + coef * (xmj[0] + xpj[0] + ymj[0] + ypj[0] + cj[0] + cj[1])
        for k in range(1, nz - 1):
            o[k] = centre * cj[k] + coef * (xmj[k] + xpj[k] + ymj[k] + ypj[k] + cj[k - 1] + cj[k + 1])
        last = nz - 1
        o[last] = centre * cj[last] + coef * (xmj[last] + xpj[last] + ymj[last] + ypj[last] + cj[last - 1]
                                              + cj[last])


@numba.njit(inline="always")
def _copy_slab(src, dst):
    """dst[...] = src for one (ny, nz) slab (element loops: parallel=True mistranslates slice copies here)."""
    for j in range(src.shape[0]):
        for k in range(src.shape[1]):
            dst[j, k] = src[j, k]


@numba.njit(inline="always")
def _add_source_slab(i, p, cov, inv_total, gain, box, p_uniform, out):
    """out += gain * max(p - cov * inv_total, 0)^2 on x-slab i, inside ``box`` only (see _source_sum)."""
    if not box[0] <= i < box[1]:
        return
    k0, k1 = box[4], box[5]
    for j in range(box[2], box[3]):
        cr, o = cov[i, j, k0:k1], out[j, k0:k1]
        if p_uniform > 0.0:
            for k in range(cr.size):
                o[k] += gain * _residual_sq(p_uniform, cr[k], inv_total)
        else:
            pr = p[i, j, k0:k1]
            for k in range(cr.size):
                o[k] += gain * _residual_sq(pr[k], cr[k], inv_total)


@_jit
def _stencil_chunk(u, coef, lo, hi, halo, old):
    """u += coef * lap(u) (ghost-copy borders, no source) on slabs lo <= i < hi, in order and in place.

    ``halo`` (2, ny, nz): the old slabs lo - 1 and hi (the edge slab itself at
    the grid's border), saved before any chunk writes; ``old`` (2, ny, nz)
    holds the last two slabs' old values, each copied aside before its slab
    is overwritten.
    """
    for i in range(lo, hi):
        cur = old[i % 2]
        _copy_slab(u[i], cur)
        xm = halo[0] if i == lo else old[(i - 1) % 2]
        xp = halo[1] if i == hi - 1 else u[i + 1]
        _stencil_slab(xm, cur, xp, u[i], coef)


@_jit
def _save_halos(u, work):
    """work[ch, 0:2] = the old slabs just outside chunk ch of u's x-slabs (see _stencil_chunk)."""
    nx, chunks = u.shape[0], work.shape[0]
    for ch in range(chunks):
        lo, hi = ch * nx // chunks, (ch + 1) * nx // chunks
        _copy_slab(u[max(lo - 1, 0)], work[ch, 0])
        _copy_slab(u[min(hi, nx - 1)], work[ch, 1])


@numba.njit(cache=True, nogil=True, parallel=True)
def _diffuse(u, p, cov, inv_total, coef, gain, n_sub, box, p_uniform, work):
    """n_sub forward-Euler substeps of u += coef * lap(u) + gain * max(p - cov * inv_total, 0)^2, in place.

    Ghost-copy borders. The source is computed rather than read from an
    array, and only inside ``box`` (see _source_sum). No second grid: each
    chunk of x-slabs is updated in order by one thread (_stencil_chunk, with
    ``work`` (chunks, 4, ny, nz): its halo, then its two old slabs), then gets
    its source. Every cell is computed the same way whatever the number of chunks.
    """
    chunks = work.shape[0]
    if chunks == 1:  # no parallel region to enter (a worker woken for it: us, ms on a busy machine)
        _diffuse_serial(u, p, cov, inv_total, coef, gain, n_sub, box, p_uniform, work)
        return
    for _ in range(n_sub):
        _save_halos(u, work)
        for ch in numba.prange(chunks):
            _diffuse_chunk(u, p, cov, inv_total, coef, gain, box, p_uniform, work, ch)


@_jit
def _diffuse_serial(u, p, cov, inv_total, coef, gain, n_sub, box, p_uniform, work):
    """:func:`_diffuse` in one chunk on the calling thread (the same cells, to the bit); compiled without
    the parallel region, which a single-threaded process then never compiles (seconds)."""
    for _ in range(n_sub):
        _save_halos(u, work)
        _diffuse_chunk(u, p, cov, inv_total, coef, gain, box, p_uniform, work, 0)


@_jit
def _diffuse_chunk(u, p, cov, inv_total, coef, gain, box, p_uniform, work, ch):
    """Chunk ``ch`` of _diffuse's substep: the stencil on its x-slabs, in order, then their source."""
    nx, chunks = u.shape[0], work.shape[0]
    lo, hi = ch * nx // chunks, (ch + 1) * nx // chunks
    _stencil_chunk(u, coef, lo, hi, work[ch, :2], work[ch, 2:])
    for i in range(lo, hi):
        _add_source_slab(i, p, cov, inv_total, gain, box, p_uniform, u[i])


@_jit
def _add_source(u, p, cov, inv_total, gain, box, p_uniform):
    """u += gain * max(p - cov * inv_total, 0)^2 inside ``box`` (see _source_sum)."""
    for i in range(box[0], box[1]):
        _add_source_slab(i, p, cov, inv_total, gain, box, p_uniform, u[i])


@_jit
def _gather_faces(u, free_cell, wall_cell, old_free, old_wall):
    """The values either side of each wall face (a free cell and its wall neighbour), before a substep."""
    for f in range(free_cell.size):
        old_free[f] = u[free_cell[f]]
        old_wall[f] = u[wall_cell[f]]


@_jit
def _insulate_faces(u, coef, free_cell, old_free, old_wall):
    """Take back, from each free cell next to a wall, what the plain stencil let flow through the face:
    u_c -= coef (u_wall - u_c), the old values (reference: wbloc.hedac.field.laplacian_walled)."""
    for f in range(free_cell.size):
        u[free_cell[f]] -= coef * (old_wall[f] - old_free[f])


@_jit
def _fill_walls(u, walls, wall_slot, free_cell, total, count):
    """Each wall cell of u (flat indices ``walls``) = the mean of its free face neighbours (0 with none); the
    faces' wall cells given as slots of ``walls`` (reference: wbloc.hedac.field.fill_walls)."""
    total[:] = 0.0
    count[:] = 0
    for f in range(free_cell.size):
        total[wall_slot[f]] += u[free_cell[f]]
        count[wall_slot[f]] += 1
    for w in range(walls.size):
        u[walls[w]] = total[w] / count[w] if count[w] else 0.0


def wall_faces(walls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The faces between free and wall cells of a 3-D bool array: (free cell, wall cell) flat indices (F,) in
    the order of the wall cells and of their neighbours (-x, +x, -y, +y, -z, +z), each face's wall cell as a
    slot of the wall cells' flat indices (W,), and those."""
    flat_walls = np.flatnonzero(walls)
    slot = np.full(walls.size, -1, dtype=np.int64)
    slot[flat_walls] = np.arange(flat_walls.size)
    index = np.arange(walls.size).reshape(walls.shape)
    faces = []
    for axis in range(3):
        for shift in (-1, 1):
            n = walls.shape[axis]
            take = slice(1, n) if shift < 0 else slice(0, n - 1)
            give = slice(0, n - 1) if shift < 0 else slice(1, n)
            here = [slice(None)] * 3
            there = [slice(None)] * 3
            here[axis], there[axis] = take, give
            wall_here, free_there = walls[tuple(here)], ~walls[tuple(there)]
            pick = wall_here & free_there
            faces.append((index[tuple(here)][pick], index[tuple(there)][pick]))
    wall_cell = np.concatenate([w for w, _ in faces])
    free_cell = np.concatenate([f for _, f in faces])
    order = np.argsort(slot[wall_cell], kind="stable")
    wall_cell, free_cell = wall_cell[order], free_cell[order]
    return free_cell.astype(np.int64), wall_cell.astype(np.int64), slot[wall_cell], flat_walls.astype(np.int64)


@numba.njit(cache=True, nogil=True, parallel=True)
def _cover_while_diffusing(cov, p, u, lower, cell, pts, eps2, radius, reach, dt, cov_integral, cell_volume, coef,
                           box, p_uniform, work, out):
    """One explicit substep's work in two tasks, run side by side when there are two threads.

    Task 0: the stamp (eq. 7) into ``cov`` and the source's integral; task 1:
    the stencil of u, which does not depend on the new coverage. out =
    [coverage integral, integral of max(e, 0)^2]; the source is then added
    by _add_source. Each task runs on one thread as the one-chunk kernels do
    (``work``: one chunk's, as in _diffuse), so the result is theirs to the
    bit whatever the threads.
    """
    for task in numba.prange(2):
        if task == 0:
            total = cov_integral + add_footprints_serial(cov, lower, cell, pts, eps2, radius, reach, dt) * cell_volume
            out[0] = total
            out[1] = _source_sum_serial(p, cov, 1.0 / total if total > 0 else 0.0, box, p_uniform) * cell_volume
        else:
            _save_halos(u, work)
            _stencil_chunk(u, coef, 0, u.shape[0], work[0, :2], work[0, 2:])


#: With several threads and one explicit substep, the stamp and the stencil run side by side when
#: the stamp adds at least this many cells per grid cell (800 agents on the localization grid: 1.1);
#: else, as with one agent, sharing each between the threads is faster.
SIDE_BY_SIDE = 0.5


class FastField:
    """One field's constants for the compiled step: the grid in 3-D, the footprint, the target's support.

    coverage, target, source, u: the field's cell arrays (viewed in 3-D, updated in place);
    eps: eq. 8's shape parameter; radius [cells]: a bound on a footprint box's half-width;
    reach [cells]: the footprint's cut-off (wbloc.hedac.field.footprint_span); coef = alpha h / dx^2
    and beta_h = beta h per explicit substep of length h, n_sub substeps per tick (explicit
    solver); explicit False: the DCT solver, which needs the source as an array; walls: the cells of
    insulated walls inside the grid (bool, the grid's shape; explicit solver only), or None.
    """

    def __init__(self, grid: Grid, coverage: np.ndarray, target: np.ndarray, source: np.ndarray, u: np.ndarray, *,
                 eps: float, radius: int, reach: float, coef: float, beta_h: float, n_sub: int,
                 explicit: bool, walls: np.ndarray | None = None) -> None:
        use_fork_safe_layer()  # before its parallel kernels can start numba's threads
        self.padding = Padding(grid)
        shape3 = self.padding.shape3
        self.coverage, self.target, self.source, self.u = (a.reshape(shape3) for a in (coverage, target, source, u))
        self.cell_volume = grid.cell_volume
        self.eps2, self.radius, self.reach = eps * eps, radius, reach
        self.coef, self.beta_h, self.n_sub, self.explicit = coef, beta_h, n_sub, explicit
        self.retarget()
        self._work: dict[int, np.ndarray] = {}  # the in-place heat step's slabs, per number of chunks
        #: The faces between free and wall cells (wall_faces), None without walls.
        self.faces = None if walls is None else wall_faces(walls.reshape(shape3))
        if self.faces is not None:
            self._flat_u = self.u.reshape(-1)  # a view: the walls' kernels index cells flat
            self._face_values = np.empty((2, self.faces[0].size))
            self._wall_sums = (np.empty(self.faces[3].size), np.empty(self.faces[3].size, dtype=np.int64))

    def retarget(self) -> None:
        """Read the target anew (its support box and whether it is uniform) after it changed."""
        self.support = support_box(self.target)  # the source is 0 outside it
        self.p_uniform = uniform_value(self.target, self.support)

    def step(self, points3: np.ndarray, dt: float, cov_integral: float) -> tuple[float, float]:
        """Eqs. 7, 9, 2, 1, 3 and (explicit) 4-5 over one tick with agents at ``points3`` (N, 3).

        Plain Python calling the compiled kernels: compiled as one function, the
        same calls took 30 % longer (measured). With one explicit substep and a
        stamp large enough (SIDE_BY_SIDE), the stamp and the stencil run side by
        side (_cover_while_diffusing); else one after the other, each shared
        over the threads' slabs. Both give the same bits.

        Returns the coverage integral after the tick and the integral of
        max(e, 0)^2. Explicit: u is advanced in place and the source array is
        not touched; DCT: the source array receives max(e, 0)^2.
        """
        cov, p, s, u = self.coverage, self.target, self.source, self.u
        lower, cell = self.padding.lower, self.padding.cell
        eps2, radius, reach, box, p_uniform = self.eps2, self.radius, self.reach, self.support, self.p_uniform
        chunks = min(numba.get_num_threads(), cov.shape[0])
        work = self._work.get(chunks)
        if work is None:
            work = self._work[chunks] = np.zeros((chunks, 4) + cov.shape[1:])
        footprint = (2.0 * reach + 1.0) ** (3 if cov.shape[2] > 1 else 2)  # cells an agent covers, about
        self._gather()
        if self.explicit and self.n_sub == 1 and chunks > 1 and \
                points3.shape[0] * footprint >= SIDE_BY_SIDE * cov.size:
            out = np.empty(2)
            _cover_while_diffusing(cov, p, u, lower, cell, points3, eps2, radius, reach, dt, cov_integral,
                                   self.cell_volume, self.coef, box, p_uniform, work[:1], out)
            cov_integral, integral_sq = out[0], out[1]
            scale = 1.0 / integral_sq if integral_sq > 0 else 0.0
            _add_source(u, p, cov, 1.0 / cov_integral if cov_integral > 0 else 0.0, self.beta_h * scale, box,
                        p_uniform)
            self._insulate(1)
            return cov_integral, integral_sq
        if chunks == 1:  # the serial kernels: a one-thread process never compiles the parallel ones (seconds)
            added = add_footprints_serial(cov, lower, cell, points3, eps2, radius, reach, dt)
            source_sum, diffuse = _source_sum_serial, _diffuse_serial
        else:
            added = add_footprints(cov, lower, cell, points3, eps2, radius, reach, dt, chunks)
            source_sum, diffuse = _source_sum, _diffuse
        cov_integral += added * self.cell_volume
        inv_total = 1.0 / cov_integral if cov_integral > 0 else 0.0
        integral_sq = source_sum(p, cov, inv_total, box, p_uniform) * self.cell_volume
        if self.explicit:
            scale = 1.0 / integral_sq if integral_sq > 0 else 0.0
            if self.faces is None:
                diffuse(u, p, cov, inv_total, self.coef, self.beta_h * scale, self.n_sub, box, p_uniform, work)
            else:  # one substep at a time, each taking back what crossed the walls' faces
                for substep in range(self.n_sub):
                    if substep:
                        self._gather()
                    diffuse(u, p, cov, inv_total, self.coef, self.beta_h * scale, 1, box, p_uniform, work)
                    self._insulate(substep + 1 == self.n_sub)
        else:
            _source(p, cov, inv_total, s)
        return cov_integral, integral_sq

    def _gather(self) -> None:
        """Before a substep: the values either side of each wall face (nothing without walls)."""
        if self.faces is not None:
            _gather_faces(self._flat_u, self.faces[0], self.faces[1], *self._face_values)

    def _insulate(self, last: bool) -> None:
        """After a plain substep: no heat through the walls' faces; after the last, the walls' ghost values."""
        if self.faces is None:
            return
        free_cell, _, slot, walls = self.faces
        _insulate_faces(self._flat_u, self.coef, free_cell, *self._face_values)
        if last:
            _fill_walls(self._flat_u, walls, slot, free_cell, *self._wall_sums)

    def fill_source(self, cov_integral: float) -> None:
        """The source array = max(e, 0)^2 of the current coverage (unnormalised), for inspection."""
        _source(self.target, self.coverage, 1.0 / cov_integral if cov_integral > 0 else 0.0, self.source)


def kernels_cached(threads: int = 1) -> bool:
    """Whether the heat field's compiled kernels for ``threads`` numba threads are in numba's disk cache, for
    this source and this numba; if not, the first field step of the process compiles them (and the rest of
    the trial's kernels), tens of seconds.

    The explicit heat step stands for them: one thread compiles the serial one; more compile the parallel one
    (which calls the serial one for a single chunk) or, with one substep and many agents, the stamp and the
    stencil side by side. An index that is empty or stale reads as not cached.
    """
    kernels = (_diffuse_serial,) if threads == 1 else (_diffuse, _cover_while_diffusing)
    try:
        return any(bool(k._cache._cache_file._load_index()) for k in kernels)
    except AttributeError:  # another numba's internals: nothing to say
        return True
