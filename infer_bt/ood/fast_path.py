"""The compiled and fused fast paths of the shipped detector, each equal to a plain path kept beside it.

Every function here has a reference it is tested against (tests/test_patch.py, test_proximity.py, test_change.py
and the detector reference fixture), so each detector's plain path stays readable top to bottom and these can be
switched off by not calling them:

* `packed_mahalanobis` — the patch Gaussians' per-cell distances, reading each precision matrix's upper triangle
  (reference: `PatchGaussian.distance_map_reference`).
* `top_k_means` — the patch score, the mean of each frame's k largest cells (reference: ``np.sort`` + mean).
* `proximity_tail` — one frame's proximity score, heatmap cells and bin masses in one compiled pass (reference:
  `ProximityScore.fuse` / `excess` / `PatchGaussian.cell_map` and ``bin_weights @ cells``).
* `elu_` — the ELU in place, compiled (reference: ``torch.nn.functional.elu``); `elu_pool_` — the same on a
  channels-last block, pooling its first channels to the cell grid in the same pass (reference: `elu_`, then
  `features.pool_to`).
* `NumpyHead` — the proximity net's head as numpy matmuls (reference: `ProximityNet.from_features`).
* `SharedPass` — the policy encoder's conv blocks and the proximity net's as one grouped conv stack (reference: the
  two nets run apart).
* `change_residual` — the change channel's per-cell residual against the shifted previous frame (reference:
  `change.residual_reference`); `camera_panorama` — its downsampled cameras side by side (reference:
  `change.panorama`).
"""

from __future__ import annotations

import numba
import numpy as np
import torch
import torch.nn.functional as F
from numpy.lib.stride_tricks import as_strided
from torch import nn

from ..compile_cache import cache_for
from .features import pool_to

CACHE = cache_for(__file__)  # numba cannot cache everywhere: see compile_cache


# Compiled when this module is imported (an explicit signature; cached beside it), not at the first step: numba's
# first compile loads SciPy's BLAS, and `one_blas_thread` must see that library to hold it to one thread.
@numba.njit("void(float32[:, :, :, ::1], int64[::1], float32[:, ::1], float32[:, ::1], float32[:, :, :, ::1])",
            cache=CACHE, nogil=True, fastmath={"reassoc", "contract", "nsz", "arcp"})  # no nnan/ninf: NaN propagates
def packed_mahalanobis(taps, channels, mean_t, packed_t, out):  # pragma: no cover - compiled
    """Squared Mahalanobis distance per cell, reading each symmetric precision matrix's upper triangle only.

    ``taps [N·cams, C_all, h, w]``, ``channels [C]`` (which of ``C_all`` the Gaussians keep), ``mean_t [C, L]``,
    ``packed_t [C(C+1)/2, L]`` (row-major upper triangles, off-diagonal entries doubled) → ``out [N, cams, h, w]``.
    Cells are the innermost axis, so every loop is a contiguous run of L = cams·h·w lanes.
    """
    n3, _, h, w = taps.shape
    c, cells = mean_t.shape
    hw = h * w
    cams = cells // hw  # three cameras, or one
    y = np.empty((c, cells), np.float32)
    acc = np.empty(cells, np.float32)
    row = np.empty(cells, np.float32)
    for f in range(n3 // cams):
        for i in range(c):
            for cam in range(cams):
                src = taps[f * cams + cam, channels[i]]
                for r in range(h):
                    for col in range(w):
                        y[i, cam * hw + r * w + col] = src[r, col] - mean_t[i, cam * hw + r * w + col]
        acc[:] = 0.0
        k = 0
        for i in range(c):
            row[:] = 0.0
            for j in range(i, c):
                pk, yj = packed_t[k], y[j]
                for m in range(cells):
                    row[m] += pk[m] * yj[m]
                k += 1
            yi = y[i]
            for m in range(cells):
                acc[m] += yi[m] * row[m]
        for cam in range(cams):
            for r in range(h):
                for col in range(w):
                    out[f, cam, r, col] = acc[cam * hw + r * w + col]


@numba.njit("float32[::1](float32[:, ::1], int64)", cache=CACHE, nogil=True)
def top_k_means(rows, k):  # pragma: no cover - compiled
    """Mean of the ``k`` largest values of each row."""
    out = np.empty(rows.shape[0], np.float32)
    for i in range(rows.shape[0]):
        ordered = np.sort(rows[i])
        total = np.float32(0.0)
        for j in range(rows.shape[1] - k, rows.shape[1]):
            total += ordered[j]
        out[i] = total / np.float32(k)
    return out


# Compiled at import, like the kernels above: see the note there on SciPy's BLAS.
@numba.njit("UniTuple(float32, 2)(float32[:, :, ::1], float32[:, :, ::1], float32[:, :, ::1], float32[:, :, ::1], "
            "float32, float32, int64, float32, float64[:, ::1], float32[:, ::1], float64[::1])", cache=CACHE, nogil=True)
def proximity_tail(dmap, estimate, mean, std, offset, weight, k, dim, bin_w, cells, masses):  # pragma: no cover - compiled
    """One frame's proximity score, heatmap cells and bin masses in one compiled pass: what `PatchGaussian.score`,
    `standardise`, `excess`, `fuse`, `PatchGaussian.cell_map` and ``bin_weights @ cells`` give, in that order of
    float32 operations (tested equal to them: they stay the batch path's). Returns (fused score, patch score); fills ``cells [h, 3w]`` and
    ``masses [3]``."""
    cams, h, w = dmap.shape
    patch = top_k_means(dmap.reshape((1, dmap.size)), k)[0]  # `PatchGaussian.score`'s own compiled function
    nearest = np.float32(0.0)
    for c in range(cams):
        for r in range(h):
            for q in range(w):
                z = (estimate[c, r, q] - mean[c, r, q]) / std[c, r, q]
                excess = weight * max(z - offset, np.float32(0.0))
                nearest = max(nearest, excess)
                cells[r, c * w + q] = max(dmap[c, r, q] - dim, np.float32(0.0)) + excess
    flat = cells.ravel()
    for b in range(bin_w.shape[0]):
        m = 0.0
        for j in range(flat.size):
            m += bin_w[b, j] * flat[j]
        masses[b] = m
    return patch + nearest, patch



# Cody-Waite split of ln 2 and Cephes' expf polynomial: exp(r) on |r| ≤ ln2 / 2 to about one float32 ulp
_LOG2E = np.float32(1.4426950408889634)
_LN2_HI = np.float32(0.693359375)
_LN2_LO = np.float32(-2.12194440e-4)


@numba.njit("void(float32[::1])", cache=CACHE, nogil=True, fastmath={"contract", "nsz", "arcp"})
def _elu_kernel(x):  # pragma: no cover - compiled
    """ELU in place on a contiguous float32 array: ``x`` where ``x ≥ 0`` (or NaN), ``exp(x) − 1`` below.

    Branch-free so that LLVM vectorises it: exp(t) = 2^k · p(r) with k = round(t / ln 2), and 2^k built from k's
    bits by selects (t is clamped to [−24, 0], where exp(t) − 1 rounds to −1 in float32 below −17). No
    reassociation: the Cody-Waite reduction depends on its order of operations.
    """
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for j in range(x.size):
        v = x[j]
        t = max(min(v, zero), np.float32(-24.0))
        k = np.int32(t * _LOG2E - np.float32(0.5))  # t ≤ 0: truncation toward zero of y − ½ rounds y
        kf = np.float32(k)
        r = (t - kf * _LN2_HI) - kf * _LN2_LO
        p = np.float32(1.9875691500e-4)
        p = p * r + np.float32(1.3981999507e-3)
        p = p * r + np.float32(8.3334519073e-3)
        p = p * r + np.float32(4.1665795894e-2)
        p = p * r + np.float32(1.6666665459e-1)
        p = p * r + np.float32(5.0000001201e-1)
        p = p * r * r + r + one
        m = -k  # 0 … 35
        s = np.float32(0.5) if (m & 1) else one
        s = s * (np.float32(0.25) if (m & 2) else one)
        s = s * (np.float32(0.0625) if (m & 4) else one)
        s = s * (np.float32(0.00390625) if (m & 8) else one)
        s = s * (np.float32(1.52587890625e-05) if (m & 16) else one)
        s = s * (np.float32(2.3283064365386963e-10) if (m & 32) else one)
        # the sum, not a select: a select compiles to a masked store, microcoded and slow on AMD cores (p·s − 1 is
        # exactly 0 for v ≥ 0, and NaN stays NaN through max)
        x[j] = (p * s - one) + max(v, zero)


def _compiled_can_take(t: torch.Tensor) -> bool:
    """A tensor the compiled kernels may overwrite through its numpy view: float32, on the CPU, no gradient."""
    return t.dtype == torch.float32 and not t.requires_grad and t.device.type == "cpu"


def elu_(x):
    """ELU in place (alpha 1) on a float32 numpy array or CPU tensor, returned; equal to ``F.elu`` within 1e-7
    (tested over [−100, 5]). On the step's small maps torch's elementwise ELU, and numpy's expm1 more so, cost a
    large share of the conv stack. Anything it cannot take in place (not contiguous, another dtype, a tensor needing
    a gradient) goes through the library's ELU instead."""
    if isinstance(x, torch.Tensor):
        if not _compiled_can_take(x):
            return F.elu(x)
        if x.is_contiguous():
            _elu_kernel(x.numpy().reshape(-1))
        elif x.dim() == 4 and x.is_contiguous(memory_format=torch.channels_last):  # what the convs give for camera images
            _elu_kernel(x.permute(0, 2, 3, 1).numpy().reshape(-1))
        else:
            return F.elu(x)
        return x
    if x.dtype != np.float32 or not x.flags.c_contiguous:
        return NumpyHead._elu(x)
    _elu_kernel(x.reshape(-1))
    return x


@numba.njit("void(float32[:, :, :, ::1], int64, float32[:, :, :, ::1], int64)", cache=CACHE, nogil=True,
            fastmath={"contract", "nsz", "arcp"})
def _elu_pool_kernel(x, keep, taps, first):  # pragma: no cover - compiled
    """ELU in place on a channels-last block ``x [N, H, W, C]``; the mean of its channels ``0 … keep−1`` over each
    window of the grid written to ``taps[:, first : first + keep]`` (``taps [N, ΣC, gh, gw]``; H, W multiples of
    gh, gw)."""
    n_, h_, w_, c_ = x.shape
    gh, gw = taps.shape[2], taps.shape[3]
    sy, sx = h_ // gh, w_ // gw
    inv = np.float32(1.0 / (sy * sx))
    acc = np.empty((gh, gw, keep), np.float32)
    for n in range(n_):
        acc[:] = 0.0
        for y in range(h_):
            row = x[n, y]
            _elu_kernel(row.reshape(w_ * c_))  # one contiguous run of W·C values
            a = acc[y // sy]
            for q in range(w_):
                cell, v = a[q // sx], row[q]
                for c in range(keep):
                    cell[c] += v[c]
        for gy in range(gh):
            for gx in range(gw):
                for c in range(keep):
                    taps[n, first + c, gy, gx] = acc[gy, gx, c] * inv


def elu_pool_(block: torch.Tensor, keep: int, taps: np.ndarray, first: int) -> bool:
    """`elu_` on a conv block, and its first ``keep`` channels average-pooled into ``taps[:, first : first + keep]``
    in the same pass; True when done. False, with nothing touched, when the block is not a channels-last float32
    map whose sides are multiples of the grid's: the caller then runs `elu_` and `features.pool_to`. The step's
    blocks are channels-last (the cameras' HWC images make the convs keep that layout), so the pooling reads each
    block while the ELU has it in cache instead of once more afterwards."""
    if not (block.dim() == 4 and _compiled_can_take(block) and block.is_contiguous(memory_format=torch.channels_last)):
        return False
    n, c, h, w = block.shape
    if not (0 < keep <= c and 0 <= first and first + keep <= taps.shape[1] and taps.shape[0] == n):
        raise ValueError(f"elu_pool_: {keep} channels of a {c}-channel block into taps[{first}:{first + keep}] "
                         f"of {tuple(taps.shape)}")  # the kernel does not check its bounds
    if h % taps.shape[2] or w % taps.shape[3]:
        return False
    _elu_pool_kernel(block.permute(0, 2, 3, 1).numpy(), keep, taps, first)
    return True


class NumpyHead:
    """The proximity net's head (full-height column conv, k×k conv, 1×1 conv) as numpy matmuls, for one frame's
    three cameras at inference.

    On a 6 × 8 grid each torch conv costs more in call overhead than in arithmetic. The k×k conv reads the conv
    features and the column summary, which is the same down every row: its features half runs as one matmul on
    an im2col buffer, its column half once per column and kernel row, and each output row sums the kernel rows
    that fall inside the grid (zero padding). Equal to `ProximityNet.from_features` up to float rounding (tested);
    weights are read once, so build it after training.
    """

    def __init__(self, net: nn.Module):  # a `proximity.ProximityNet`
        col, conv, out = net.column, net.head[0], net.head[2]
        o, c, h, _ = col.weight.shape
        k = conv.kernel_size[0]
        self.k = k
        self.col_w = np.ascontiguousarray(col.weight.detach().numpy()[..., 0].reshape(o, c * h).T)  # [C·h, C]
        self.col_b = col.bias.detach().numpy().copy()
        w = conv.weight.detach().numpy()  # [O, 2C, k, k]: the features' C channels, then the column's
        # im2col order (kernel row, kernel column, channel) -> O, then the conv's bias against a column of ones
        self.feat_w = np.concatenate([w[:, :c].transpose(2, 3, 1, 0).reshape(k * k * c, -1), conv.bias.detach().numpy()[None]])
        # (kernel column, channel) -> (kernel row, O): one matmul gives every kernel row's column term
        self.col_conv_w = np.ascontiguousarray(w[:, c:].transpose(3, 1, 2, 0).reshape(k * c, k * w.shape[0]))
        r = np.arange(h)[:, None] + np.arange(k)[None] - k // 2
        self.rows = ((r >= 0) & (r < h)).astype(np.float32)  # [h, k]: kernel rows inside the grid per output row
        self.out_w = np.ascontiguousarray(out.weight.detach().numpy()[:, :, 0, 0].T)  # [O, 1]
        self.out_b = np.float32(out.bias.detach().numpy()[0])
        self._buffers: tuple | None = None  # per batch size: zero-bordered inputs and their window views

    @staticmethod
    def _elu(x: np.ndarray) -> np.ndarray:
        """The plain path of `elu_` (any dtype or layout; ``x`` is overwritten)."""
        neg = np.expm1(np.minimum(x, 0.0))  # max(x, 0) + expm1(min(x, 0)) is ELU exactly
        return np.maximum(x, 0.0, out=x).__iadd__(neg)

    def _buffers_for(self, n: int, c: int, h: int, w: int) -> tuple:
        """Zero-bordered buffers for the features and the column summary, with strided views of every k×k
        (k×1) window: filling the im2col buffer is then one copy, not k² (each numpy call in the step starts
        from a cold cache, so fewer calls is faster)."""
        if self._buffers is None or self._buffers[0].shape[0] != n:
            k, r = self.k, self.k // 2
            pad = np.zeros((n, h + 2 * r, w + 2 * r, c), np.float32)
            cols = np.ones((n, h, w, k * k * c + 1), np.float32)  # the last column stays 1 (the bias)
            col_pad = np.zeros((n, w + 2 * r, c), np.float32)
            s, cs = pad.strides, col_pad.strides
            windows = as_strided(pad, (n, h, w, k, k, c), (s[0], s[1], s[2], s[1], s[2], s[3]), writeable=False)
            col_windows = as_strided(col_pad, (n, w, k, c), (cs[0], cs[1], cs[1], cs[2]), writeable=False)
            self._buffers = (pad, cols, col_pad, windows, col_windows)
        return self._buffers

    def __call__(self, a: np.ndarray) -> np.ndarray:
        """The conv blocks' output ``a [N, C, h, w]`` (float32) → the estimate per cell ``[N, h, w]``."""
        n, c, h, w = a.shape
        k, r = self.k, self.k // 2
        pad, cols, col_pad, windows, col_windows = self._buffers_for(n, c, h, w)
        col = elu_(a.transpose(0, 3, 1, 2).reshape(n * w, c * h) @ self.col_w + self.col_b)  # [N·w, C]
        col_pad[:, r : r + w] = col.reshape(n, w, c)
        per_row = (col_windows.reshape(n * w, k * c) @ self.col_conv_w).reshape(n, w, k, -1)  # [N, w, kernel row, O]
        col_term = np.matmul(self.rows, per_row).transpose(0, 2, 1, 3)  # [N, h, w, O]
        pad[:, r : r + h, r : r + w] = a.transpose(0, 2, 3, 1)
        cols[..., :-1].reshape(n, h, w, k, k, c)[...] = windows  # splitting the last axis: a view of cols
        hidden = (cols.reshape(n * h * w, -1) @ self.feat_w).reshape(n, h, w, -1)
        hidden += col_term
        hidden = elu_(hidden.reshape(n * h * w, -1))
        return (hidden @ self.out_w).reshape(n, h, w) + self.out_b


class SharedPass(nn.Module):
    """The policy encoder's conv blocks and the proximity net's as one stack of grouped convolutions.

    Both read the same camera images through blocks of the same shapes, so each block runs as one conv call with
    both nets' filters (the first on the shared input, the later ones with ``groups=2``) instead of two. Outputs
    equal the separate passes up to float rounding. It pays over whole runs more than in the isolated step
    (docs/results.md).
    """

    def __init__(self, policy_net: nn.Sequential, prox: nn.Module):  # prox: a `proximity.ProximityNet`
        super().__init__()
        a = [m for m in policy_net if isinstance(m, nn.Conv2d)]
        b = [m for m in prox.encoder if isinstance(m, nn.Conv2d)]
        if not SharedPass.compatible(policy_net, prox):
            raise ValueError("the policy encoder and the proximity net have different block shapes")
        self.split = [c.out_channels for c in a]
        self.convs = nn.ModuleList()
        for i, (ca, cb) in enumerate(zip(a, b)):
            conv = nn.Conv2d(ca.in_channels * (1 if i == 0 else 2), 2 * ca.out_channels, ca.kernel_size, ca.stride,
                             ca.padding, groups=1 if i == 0 else 2)
            with torch.no_grad():
                conv.weight.copy_(torch.cat([ca.weight, cb.weight], 0))
                conv.bias.copy_(torch.cat([ca.bias, cb.bias], 0))
            self.convs.append(conv)
        self.prox = prox
        self.head = NumpyHead(prox)
        for p in self.parameters():
            p.requires_grad_(False)

    @staticmethod
    def compatible(policy_net: nn.Sequential, prox: nn.Module) -> bool:
        def shape(net):
            return [(m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding) if isinstance(m, nn.Conv2d)
                    else type(m) for m in net]
        return prox.cfg.downsample == 1 and shape(policy_net) == shape(prox.encoder)

    def pooled(self, x: torch.Tensor, grid: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x [N, 3, H, W]`` → (the policy encoder's last feature map, its blocks pooled to ``grid`` as
        `pooled_taps` gives them, and the proximity net's last block, for `estimate`).

        Each block's ELU and the pooling of the policy's channels are one compiled pass (`elu_pool_`); where that
        does not apply, the block is pooled with both nets' channels and the policy's sliced off after (picking
        channels before pooling, ``index_select``, copied every block and cost several times as long).
        The head is left to `estimate` so the caller can run it with its other numpy work.
        """
        taps = np.empty((x.shape[0], sum(self.split), *grid), np.float32)
        first, h = 0, x
        for conv, c in zip(self.convs, self.split):
            h = conv(h)
            if not elu_pool_(h, c, taps, first):  # a contiguous or odd-sized block: the plain ELU and pooling
                h = elu_(h)
                taps[:, first: first + c] = pool_to(h, grid)[:, :c].numpy()
            first += c
        return h[:, : self.split[-1]], torch.from_numpy(taps), h[:, self.split[-1]:]

    def estimate(self, prox_features: torch.Tensor) -> np.ndarray:
        """The proximity net's estimate ``[N, h, w]`` from its last block (`pooled`'s third output)."""
        return self.head(prox_features.numpy())


@numba.njit("float32[:, ::1](float32[:, :, ::1], float32[:, :, ::1], int64, int64, int64, int64)", cache=CACHE, nogil=True,
            fastmath={"reassoc", "contract", "nsz", "arcp"})
def change_residual(prev, cur, shift, shift_rows, cell, centre):  # pragma: no cover - compiled
    """Per ``cell`` block of ``cur [H, W, 3]``, the smallest mean |cur − prev shifted| (summed over colour) over column
    shifts ``centre ± shift`` and row shifts ``± shift_rows``; pixels from outside the frame repeat its edge."""
    H, W, _ = cur.shape
    h, w = H // cell, W // cell
    px = shift + abs(centre)
    Wp = W + 2 * px
    # the previous frame, edge-padded once, rows flattened with their colours: every inner loop is contiguous
    pad = np.empty((H + 2 * shift_rows, Wp * 3), np.float32)
    for y in range(H + 2 * shift_rows):
        sy = min(max(y - shift_rows, 0), H - 1)
        for x in range(Wp):
            sx = min(max(x - px, 0), W - 1)
            for c in range(3):
                pad[y, x * 3 + c] = prev[sy, sx, c]
    flat = cur.reshape(H, W * 3)
    # shifts nearest the expected one first, so the best match is usually found early; a shift stops once its
    # partial sum reaches the best so far (sums of |differences| only grow), which leaves the minimum exact
    n = (2 * shift_rows + 1) * (2 * shift + 1)
    order = np.empty((n, 2), np.int64)
    k = 0
    for r in range(shift + shift_rows + 1):
        for dy in range(-shift_rows, shift_rows + 1):
            for d in range(-shift, shift + 1):
                if abs(dy) + abs(d) == r:
                    order[k, 0] = dy
                    order[k, 1] = centre + d
                    k += 1
    best = np.empty((h, w), np.float32)
    inv = np.float32(1.0 / (cell * cell))
    L = cell * 3
    for cy in range(h):
        for cx in range(w):
            b = np.float32(np.inf)
            for s in range(n):
                dy = order[s, 0]
                off = (px - order[s, 1]) * 3
                t = np.float32(0.0)
                for yy in range(cell):
                    y = cy * cell + yy
                    a = flat[y, cx * L: cx * L + L]
                    q = pad[y + dy + shift_rows, cx * L + off: cx * L + off + L]
                    for j in range(L):
                        t += abs(a[j] - q[j])
                    if t >= b:
                        break
                if t < b:
                    b = t
            best[cy, cx] = b * inv
    return best


@numba.njit("float32[:, :, ::1](uint8[:, :, :, ::1], int64)", cache=CACHE, nogil=True)
def camera_panorama(images, d):  # pragma: no cover - compiled
    """``[3, H, W, 3]`` uint8 cameras → ``[H/d, 3W/d, 3]`` float32 in [0, 1]: side by side, each d × d block averaged."""
    n, H, W, _ = images.shape
    h, w = H // d, W // d
    out = np.zeros((h, n * w, 3), np.float32)
    scale = np.float32(1.0 / (255.0 * d * d))
    for cam in range(n):
        for y in range(h * d):
            for x in range(w * d):
                o = cam * w + x // d
                for c in range(3):
                    out[y // d, o, c] += images[cam, y, x, c]
    for y in range(h):
        for x in range(n * w):
            for c in range(3):
                out[y, x, c] *= scale
    return out
