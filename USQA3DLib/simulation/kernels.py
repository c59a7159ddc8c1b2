"""Numba kernels of the B-mode model: the phantom-fixed scatterer field, its splatting onto the image
grid, and the exact inside test of the inclusions per pixel.

The scatterer field is procedural: the Phantom frame is cut into cubic cells of ``cell`` mm holding
``round(density * cell^3)`` scatterers each (one, as the B-mode model sizes the cells: a jittered grid),
at uniform random positions in the cell with circular complex Gaussian amplitudes. They come from a
counter-based random generator seeded by (cell index, seed), so the same tissue holds the same
scatterers in every frame, whatever the order frames are made in.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from USQA3DLib.phantom.definition import Phantom
from USQA3DLib.phantom.geometry import prism_inradius

KIND_CODES = {"sphere": 0, "ellipsoid": 1, "cylinder": 2, "prism": 3}
#: Scatterers farther than this many elevation sigmas from the image plane are left out: their echo
#: amplitude is below exp(-2^2 / 2) = 13.5 % of an in-plane one, and they carry 0.5 % of the slice's echo power.
ELEVATION_CUTOFF = 2.0


def inclusion_arrays(phantom: Phantom) -> tuple[np.ndarray, ...]:
    """Inclusions packed for the kernels: codes (n,), labels (n,), PhantomToInclusion rotations (n, 3, 3),
    centres (n, 3) (mm), dims (n, 3) and bounding radii (n,) (mm)."""
    n = len(phantom.inclusions)
    codes = np.zeros(n, np.int64)
    labels = np.zeros(n, np.int64)
    rotations = np.zeros((n, 3, 3))
    centres = np.zeros((n, 3))
    dims = np.zeros((n, 3))
    radii = np.zeros(n)
    for m, inclusion in enumerate(phantom.inclusions):
        d = inclusion.dimensions
        codes[m], labels[m] = KIND_CODES[inclusion.kind], inclusion.label
        rotations[m] = inclusion.pose[:3, :3].T
        centres[m] = inclusion.pose[:3, 3]
        if inclusion.kind == "sphere":
            dims[m] = (d["radius"], 0.0, 0.0)
        elif inclusion.kind == "ellipsoid":
            dims[m] = d["semi_axes"]
        elif inclusion.kind == "cylinder":
            dims[m] = (d["radius"], d["height"] / 2.0, 0.0)
        else:
            dims[m] = (d["side"], d["length"] / 2.0, prism_inradius(d["side"]))
        low, high = inclusion.bounds_mm()
        radii[m] = 0.5 * float(np.linalg.norm(high - low))
    return codes, labels, rotations, centres, dims, radii


@numba.njit(cache=True, nogil=True, inline="always")
def _inside(code, rots, centres, dims, m, px, py, pz) -> bool:
    dx, dy, dz = px - centres[m, 0], py - centres[m, 1], pz - centres[m, 2]
    x = rots[m, 0, 0] * dx + rots[m, 0, 1] * dy + rots[m, 0, 2] * dz
    y = rots[m, 1, 0] * dx + rots[m, 1, 1] * dy + rots[m, 1, 2] * dz
    z = rots[m, 2, 0] * dx + rots[m, 2, 1] * dy + rots[m, 2, 2] * dz
    if code == 0:
        return x * x + y * y + z * z <= dims[m, 0] * dims[m, 0]
    if code == 1:
        return (x / dims[m, 0]) ** 2 + (y / dims[m, 1]) ** 2 + (z / dims[m, 2]) ** 2 <= 1.0
    if code == 2:
        return x * x + y * y <= dims[m, 0] * dims[m, 0] and abs(z) <= dims[m, 1]
    h = 0.8660254037844386
    r_in = dims[m, 2]
    return y >= -r_in and h * x + 0.5 * y <= r_in and -h * x + 0.5 * y <= r_in and abs(z) <= dims[m, 1]


@numba.njit(cache=True, nogil=True, inline="always")
def label_of(codes, labels, rots, centres, dims, radii, px, py, pz) -> int:
    """Label of the inclusion holding Phantom point (px, py, pz), 0 if none."""
    for m in range(codes.shape[0]):
        dx, dy, dz = px - centres[m, 0], py - centres[m, 1], pz - centres[m, 2]
        if dx * dx + dy * dy + dz * dz > radii[m] * radii[m]:
            continue
        if _inside(codes[m], rots, centres, dims, m, px, py, pz):
            return labels[m]
    return 0


@numba.njit(cache=True, nogil=True)
def label_plane(matrix, x, y, codes, labels, rots, centres, dims, radii, out) -> None:
    """Labels of the pixel centres: ``out[j, i]`` for Probe point (x[i], y[j], 0) mapped by ProbeToPhantom
    ``matrix`` (4x4); ``out`` is uint8 (rows, columns)."""
    for j in range(y.shape[0]):
        for i in range(x.shape[0]):
            px = matrix[0, 0] * x[i] + matrix[0, 1] * y[j] + matrix[0, 3]
            py = matrix[1, 0] * x[i] + matrix[1, 1] * y[j] + matrix[1, 3]
            pz = matrix[2, 0] * x[i] + matrix[2, 1] * y[j] + matrix[2, 3]
            out[j, i] = label_of(codes, labels, rots, centres, dims, radii, px, py, pz)


@numba.njit(cache=True, nogil=True, inline="always")
def _mix(state: np.uint64) -> np.uint64:
    z = state
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, nogil=True, inline="always")
def _uniform(state: np.uint64) -> tuple:
    state = state + np.uint64(0x9E3779B97F4A7C15)
    return state, (float(_mix(state) >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, nogil=True)
def _cell_state(cx: int, cy: int, cz: int, seed: int) -> np.uint64:
    state = _mix(np.uint64(seed) * np.uint64(0xD1B54A32D192ED03) + np.uint64(cx + 1048576))
    state = _mix(state ^ (np.uint64(cy + 1048576) * np.uint64(0xABC98388FB8FAC03)))
    return _mix(state ^ (np.uint64(cz + 1048576) * np.uint64(0x8CB92BA72F3D8DD7)))


@numba.njit(cache=True, nogil=True)
def _slab_cells(rot, t, half_width, depth, zmax, block, cell) -> np.ndarray:
    """Cell index ranges [start, stop) (3, 2) along Phantom x, y, z of the box around the slice, in the block."""
    bounds = np.empty((3, 2), np.int64)
    for a in range(3):
        lo, hi = 1e30, -1e30
        for ex in (-half_width, half_width):
            for ey in (0.0, depth):
                for ez in (-zmax, zmax):
                    v = t[a] + rot[a, 0] * ex + rot[a, 1] * ey + rot[a, 2] * ez
                    lo, hi = min(lo, v), max(hi, v)
        bounds[a, 0] = int(math.floor(max(lo, 0.0) / cell))
        bounds[a, 1] = int(math.ceil(min(hi, block[a]) / cell))
    return bounds


@numba.njit(cache=True, nogil=True, fastmath=True)
def splat_field(probe_to_phantom, block, top_z, seed, density, cell, grid, beam, k2, alpha, incl, bend,
                out_re, out_im) -> int:
    """Add the field's echoes to the complex baseband grid (``out_re``, ``out_im``, float32 (rows, cols)).

    Args:
        probe_to_phantom: ProbeToPhantom (4x4). block: block size (3,) (mm); the agar fills [0, block].
        top_z: z (mm) of the block's top surface, where the beams enter the agar.
        seed, density (scatterers per mm^3), cell (mm): the scatterer field.
        grid: (x0, sx, y0, sy, half_width_max, zmax) of the image grid (mm).
        beam: (sigma_focus, focus F, Rayleigh range zR) of the elevation beam (mm), then the displayed-depth
            factors (water, agar) of the speed-of-sound mismatch (1, 1 = every medium at the scanner's speed).
        k2: twice the wavenumber (rad/mm) for the round-trip phase. alpha: round-trip attenuation (Np/mm).
        incl: the tuple from :func:`inclusion_arrays` (scatterers inside an inclusion are absent).
        bend: the refracted beams of this pose (:func:`along_beams`; all zeros = straight beams).
    Returns the number of scatterers splatted.
    """
    codes, labels, rots, centres, dims, radii = incl
    x0, sx, y0, sy, half_width, zmax = grid
    sigma0, focus, rayleigh, kw, ka = beam
    rows, cols = out_re.shape
    depth = y0 + sy * (rows - 1)
    rot = probe_to_phantom[:3, :3]
    t = probe_to_phantom[:3, 3]
    cells = _slab_cells(rot, t, half_width, depth, zmax + bend[12], block, cell)
    per_cell = max(1, int(round(density * cell * cell * cell)))
    margin = 0.8660254037844386 * cell
    down = -rot[2, 1]  # path in water along the beam at lateral x: (t_z + rot_z0 x - top) / down
    count = 0
    for cx in range(cells[0, 0], cells[0, 1]):
        for cy in range(cells[1, 0], cells[1, 1]):
            for cz in range(cells[2, 0], cells[2, 1]):
                gx, gy, gz = (cx + 0.5) * cell - t[0], (cy + 0.5) * cell - t[1], (cz + 0.5) * cell - t[2]
                qz = rot[0, 2] * gx + rot[1, 2] * gy + rot[2, 2] * gz
                if abs(qz) > zmax + bend[12] + margin:
                    continue
                qx = rot[0, 0] * gx + rot[1, 0] * gy + rot[2, 0] * gz
                qy = rot[0, 1] * gx + rot[1, 1] * gy + rot[2, 1] * gz
                qx, qy, qz = along_beams(bend, qx, qy, qz)
                if abs(qz) > zmax + margin or abs(qx) > half_width + margin or qy < -margin or qy > depth + margin:
                    continue
                state = _cell_state(cx, cy, cz, seed)
                near = max(abs(qy - focus) - margin, 0.0) / rayleigh
                if abs(qz) > ELEVATION_CUTOFF * sigma0 * math.sqrt(1.0 + near * near) + margin:
                    continue
                for _ in range(per_cell):
                    # always draw all five numbers: a scatterer's values must not depend on the pose
                    state, u1 = _uniform(state)
                    state, u2 = _uniform(state)
                    state, u3 = _uniform(state)
                    state, u4 = _uniform(state)
                    state, u5 = _uniform(state)
                    px, py, pz = (cx + u1) * cell, (cy + u2) * cell, (cz + u3) * cell
                    if px > block[0] or py > block[1] or pz > block[2]:
                        continue
                    gx, gy, gz = px - t[0], py - t[1], pz - t[2]
                    qz = rot[0, 2] * gx + rot[1, 2] * gy + rot[2, 2] * gz
                    qy = rot[0, 1] * gx + rot[1, 1] * gy + rot[2, 1] * gz
                    qx = rot[0, 0] * gx + rot[1, 0] * gy + rot[2, 0] * gz
                    qx, qy, qz = along_beams(bend, qx, qy, qz)
                    ratio = math.sqrt(1.0 + ((qy - focus) / rayleigh) ** 2)
                    if abs(qz) > ELEVATION_CUTOFF * sigma0 * ratio:
                        continue
                    if abs(qx) > half_width + sx or qy < y0 - sy or qy > depth + sy:
                        continue
                    if label_of(codes, labels, rots, centres, dims, radii, px, py, pz) > 0:
                        continue
                    magnitude = math.sqrt(-math.log(u4))  # |a| of a circular complex Gaussian, E|a|^2 = 1
                    water = (t[2] + rot[2, 0] * qx - top_z) / down if down > 1e-9 else 0.0
                    agar = max(qy - max(water, 0.0), 0.0)
                    sigma = sigma0 * ratio
                    weight = magnitude * math.exp(-0.5 * (qz / sigma) ** 2 - alpha * agar) / ratio
                    shown = kw * (qy - agar) + ka * agar  # where the echo's time of flight puts it
                    _deposit(qx, shown, weight, 2.0 * math.pi * u5 - k2 * shown, grid, out_re, out_im)
                    count += 1
    return count


#: Length of the array :func:`along_beams` reads: flag, water path w0 (mm) and its slope dw/dx, the 3x3
#: inverse of [e1 | d | m] row by row, and how far (mm) the refracted plane departs from the straight one.
BEND_SIZE = 13


@numba.njit(cache=True, nogil=True, inline="always")
def along_beams(bend, qx, qy, qz) -> tuple:
    """Where an agar point (Probe qx, qy, qz, mm) lies against the refracted beams: (lateral x of its beam,
    path length along that beam from the face, distance from the refracted image plane), all mm.

    Each beam leaves the face at (x, 0, 0) along +y, meets the surface at S(x) = (x, w0 + g x, 0) and goes on
    along the refracted direction d; ``m`` is the unit normal of the plane the refracted beams sweep. A
    point Q = S(0) + x e1 + s d + z m (e1 = dS/dx) is on beam x, s mm past the surface, z mm off the plane.
    With ``bend[0] == 0`` (straight beams) the Probe coordinates are returned as they are.
    """
    if bend[0] == 0.0:
        return qx, qy, qz
    ry = qy - bend[1]
    lx = bend[3] * qx + bend[4] * ry + bend[5] * qz
    ls = bend[6] * qx + bend[7] * ry + bend[8] * qz
    lz = bend[9] * qx + bend[10] * ry + bend[11] * qz
    return lx, bend[1] + bend[2] * lx + ls, lz


@numba.njit(cache=True, nogil=True, inline="always")
def _deposit(qx, qy, weight, angle, grid, out_re, out_im) -> None:
    """Add the echo ``weight * exp(i angle)`` at Probe (qx, qy) bilinearly onto the grid."""
    x0, sx, y0, sy, half_width, zmax = grid
    rows, cols = out_re.shape
    fi = (qx - x0) / sx
    fj = (qy - y0) / sy
    i0 = int(math.floor(fi))
    j0 = int(math.floor(fj))
    if i0 < -1 or i0 >= cols or j0 < -1 or j0 >= rows:
        return
    re, im = weight * math.cos(angle), weight * math.sin(angle)
    wi, wj = fi - i0, fj - j0
    for dj in range(2):
        j = j0 + dj
        if j < 0 or j >= rows:
            continue
        wy = wj if dj else 1.0 - wj
        for di in range(2):
            i = i0 + di
            if i < 0 or i >= cols:
                continue
            w = wy * (wi if di else 1.0 - wi)
            out_re[j, i] += re * w
            out_im[j, i] += im * w


@numba.njit(cache=True, nogil=True)
def _splat(rot, t, px, py, pz, magnitude, phase, grid, beam, k2, alpha, top_z, down, bend, out_re,
           out_im) -> int:
    """Splat one scatterer (Phantom point, complex amplitude) with the beam's weights; 1 if in the slice."""
    sigma0, focus, rayleigh, kw, ka = beam
    gx, gy, gz = px - t[0], py - t[1], pz - t[2]
    qx = rot[0, 0] * gx + rot[1, 0] * gy + rot[2, 0] * gz
    qy = rot[0, 1] * gx + rot[1, 1] * gy + rot[2, 1] * gz
    qz = rot[0, 2] * gx + rot[1, 2] * gy + rot[2, 2] * gz
    if pz <= top_z:  # in the agar: along the refracted beams
        qx, qy, qz = along_beams(bend, qx, qy, qz)
    ratio = math.sqrt(1.0 + ((qy - focus) / rayleigh) ** 2)
    sigma = sigma0 * ratio
    if abs(qz) > ELEVATION_CUTOFF * sigma:
        return 0
    water = (t[2] + rot[2, 0] * qx - top_z) / down if down > 1e-9 else 0.0
    agar = max(qy - max(water, 0.0), 0.0)
    weight = magnitude * math.exp(-0.5 * (qz / sigma) ** 2 - alpha * agar) / ratio
    shown = kw * (qy - agar) + ka * agar
    _deposit(qx, shown, weight, phase - k2 * shown, grid, out_re, out_im)
    return 1


@numba.njit(cache=True, nogil=True)
def splat_points(probe_to_phantom, points, amplitudes, grid, beam, k2, alpha, top_z, bend, out_re,
                 out_im) -> int:
    """Splat extra point scatterers (Phantom points (n, 3), real amplitudes (n,)), e.g. bubbles or a wire;
    ``bend`` as for :func:`splat_field`."""
    rot = probe_to_phantom[:3, :3]
    t = probe_to_phantom[:3, 3]
    count = 0
    for n in range(points.shape[0]):
        count += _splat(rot, t, points[n, 0], points[n, 1], points[n, 2], amplitudes[n], 0.0, grid, beam, k2,
                        alpha, top_z, -rot[2, 1], bend, out_re, out_im)
    return count


@numba.njit(cache=True, nogil=True, fastmath=True)
def separable_filter(re, im, kernel_x, kernel_y, out_re, out_im, tmp_re, tmp_im) -> None:
    """Zero-padded separable correlation of the complex image (re, im) (rows, cols) with ``kernel_x`` along
    columns (lateral) and ``kernel_y`` along rows (axial), both odd-length and centred. Single-threaded,
    fixed summation order: the same input gives the same bits."""
    rows, cols = re.shape
    hx = kernel_x.shape[0] // 2
    tmp_re[:] = 0.0
    tmp_im[:] = 0.0
    out_re[:] = 0.0
    out_im[:] = 0.0
    for j in range(rows):
        _row_correlate(re[j], im[j], kernel_x, hx, tmp_re[j], tmp_im[j])
    _axial_pass(tmp_re, tmp_im, kernel_y, out_re, out_im)


@numba.njit(cache=True, nogil=True, fastmath=True)
def separable_filter_rows(re, im, bank_x, kernel_y, out_re, out_im, tmp_re, tmp_im) -> None:
    """As :func:`separable_filter`, with a lateral kernel per row: ``bank_x`` (rows, odd length), centred."""
    rows, cols = re.shape
    hx = bank_x.shape[1] // 2
    tmp_re[:] = 0.0
    tmp_im[:] = 0.0
    out_re[:] = 0.0
    out_im[:] = 0.0
    for j in range(rows):
        _row_correlate(re[j], im[j], bank_x[j], hx, tmp_re[j], tmp_im[j])
    _axial_pass(tmp_re, tmp_im, kernel_y, out_re, out_im)


@numba.njit(cache=True, nogil=True, fastmath=True)
def _axial_pass(tmp_re, tmp_im, kernel_y, out_re, out_im) -> None:
    """Add ``kernel_y`` (odd length, centred) correlated along rows of (tmp_re, tmp_im) into (out_re, out_im),
    zero-padded, in a fixed summation order."""
    rows = tmp_re.shape[0]
    hy = kernel_y.shape[0] // 2
    for j in range(rows):
        target_re, target_im = out_re[j], out_im[j]
        for k in range(max(0, hy - j), min(kernel_y.shape[0], rows - j + hy)):
            _axpy(kernel_y[k], tmp_re[j + k - hy], target_re)
            _axpy(kernel_y[k], tmp_im[j + k - hy], target_im)


@numba.njit(cache=True, nogil=True, fastmath=True)
def _axpy(w, x, y) -> None:
    for i in range(x.shape[0]):
        y[i] += w * x[i]


@numba.njit(cache=True, nogil=True, fastmath=True)
def _row_correlate(re, im, kernel, half, out_re, out_im) -> None:
    cols = re.shape[0]
    for k in range(kernel.shape[0]):
        off = k - half
        lo, hi = max(0, -off), min(cols, cols - off)
        _axpy(kernel[k], re[lo + off:hi + off], out_re[lo:hi])
        _axpy(kernel[k], im[lo + off:hi + off], out_im[lo:hi])


@numba.njit(cache=True, nogil=True, fastmath=True)
def envelope_tgc(re, im, gain, fov, out) -> None:
    """``out[j, i] = |re + i im| * gain[j]`` inside the field of view ``fov`` (bool (rows, cols)), else 0."""
    rows, cols = re.shape
    for j in range(rows):
        g = gain[j]
        for i in range(cols):
            out[j, i] = math.sqrt(re[j, i] * re[j, i] + im[j, i] * im[j, i]) * g if fov[j, i] else 0.0


@numba.njit(cache=True, nogil=True, fastmath=True)
def log_compress(envelope, offset, scale, out) -> None:
    """``out = clip(offset + scale * log10(envelope), 0, 255)`` as uint8 (truncated); 0 where envelope <= 0."""
    rows, cols = envelope.shape
    for j in range(rows):
        for i in range(cols):
            value = envelope[j, i]
            gray = offset + scale * math.log10(value) if value > 0.0 else 0.0
            out[j, i] = np.uint8(min(max(gray, 0.0), 255.0))
