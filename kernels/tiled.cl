/* Tiled gather convolution: one work-group per TV x TU tile of output pixels of VB output
 * views, every source view staged once in local memory (gpulf render_slice and convolve on
 * GPUs; the layout is packed by gpulf.backends.tiles, whose docstring is the reference).
 *
 *   out[k, v, u, c] = A_c / B,   A_c = sum_i w_i W[p_i] x[p_i, c],   B = sum_i w_i W[p_i]
 *
 * with p_i = (t0 + dt_i, s0 + ds_i, v + dv_i, u + du_i) over in-bounds samples (zero
 * padding); out = 0 and weight 0 where B <= min_weight; both clipped to [0, 1] with CLAMP.
 * The output is normalised here: the host reads finished pixels.
 *
 * Parallel structure. Taps come grouped by source view (groups, with a box origin dv0, du0)
 * and cut into quads (up to four taps at columns du .. du + 3 of one row dv). For each group the
 * work-group stages rows v_t + dv0 .. (its `rows`) and columns u_t + du0 .. + TU + HU of
 * the source view, every channel in its own float plane (zeros outside the image), then
 * each work-item, owning R rows x Q adjacent columns, loads Q + n - 1 staged samples of a
 * row into registers per quad of width n (the column of its last non-zero weight, 1 .. 4) and
 * channel and applies the quad's n weights: n Q multiply-adds per Q + n - 1 local loads, no
 * multiply-adds by the zero weights of narrow quads (hyperfan taps lie in thin streaks: about
 * two per row). The row pitch RP is chosen by the host so that a warp's work-items read
 * distinct banks, and the plane stride PS so that a warp's staging store writes distinct ones.
 *
 * Staging is much of the kernel's time: on an NVIDIA H200 (17x17x1024x1024x3, hyperfans of
 * bench/gpu.py) a slice with its global loads replaced by constants ran 1.25x (40,000 taps)
 * to 1.8x (2,000 taps) faster. So a row is staged by one warp (TW work-items), each lane
 * issuing all its KF loads of the row (two rows at a time) before its first store, with one
 * 64-bit index per row; a flat loop over the tile (one load, then its store, some 25 integer
 * operations per float) was 1.2x (40,000 taps) to 1.6x (2,000 taps) slower. Each float's
 * column and plane are worked out once per work-item, and a group staged wholly inside the
 * image skips the bounds tests: index arithmetic kept the integer pipe the busiest (Nsight
 * Compute on the CUDA build of this source, bench/tiled_cuda.py).
 * A group's quads (offsets and weights, at most QL) are staged in local memory with its
 * samples: read from global memory at every quad they cost a quarter of the kernel's time
 * (NVIDIA H100, 40,000 taps). The next group's descriptor and the next quad are read while
 * the current ones are applied.
 *
 * Weights: with HAS_WEIGHT the weight map W is staged as one more plane and the channels
 * are staged as W x; B is then that plane's sum. Without a weight map and with HOST_WEIGHT,
 * B comes from the prefix table `btab` of the per-offset weight sums (one output view,
 * VB = 1); otherwise an indicator plane (1 inside the image) is staged and summed.
 *
 * Accumulation: QB quads are summed in plain float32 (fused multiply-adds; a zero weight
 * adds an exact zero), each block's partial added to the running sums with Kahan
 * compensation: the bound of gpulf.backends.base with blocks of 4 QB taps. The table
 * weight is within 7 u S_B (gpulf.backends.tiles).
 *
 * Compile-time: NC (channels), HAS_WEIGHT, HOST_WEIGHT, HALF (x and W stored as IEEE half,
 * read by vload_half), CLAMP, TU, TV, Q, R, HU, HV, RP, PS, QB, VB, QL.
 * Linear indices are `long`: a light field may hold more than 2^31 samples.
 */
#ifndef HALF
#define HALF 0
#endif
#if HALF
#define STORE_T half
#define LOAD(p, i) vload_half((i), (p))
#else
#define STORE_T float
#define LOAD(p, i) ((p)[(i)])
#endif
#if HAS_WEIGHT || !HOST_WEIGHT
#define NP (NC + 1) /* staged planes: the channels and the weight (or indicator) */
#else
#define NP NC
#endif
#define NTU (TU / Q)
#define NTH (NTU * (TV / R))
#define ROWS (TV + HV)
#define WS (TU + HU)       /* staged columns */
#define PLANE PS           /* floats per staged plane (>= ROWS RP, chosen by the host) */
#define WIN (Q + 3)        /* a quad's register window */
#define SE (WS * NC)       /* floats of one staged row in global memory */
#if NTH % 32 == 0
#define TW 32              /* work-items staging one row: a warp */
#else
#define TW NTH             /* (a work-group that is no whole number of warps: all of it) */
#endif
#define NSW (NTH / TW)     /* rows staged at once */
#define KF ((SE + TW - 1) / TW) /* floats of a row per work-item */
#define KW ((WS + TW - 1) / TW) /* weight columns of a row per work-item */

/* Adds a quad of width n (a constant where it is called, so each width gets its own code)
 * to the sums p[r][ch][q] of one output view: per row and plane, Q + n - 1 staged samples
 * loaded into registers and n Q multiply-adds. */
static inline __attribute__((always_inline)) void apply_quad(const int n, __local const float *at,
                                                           const float4 w, float p[R][NP][Q])
{
#pragma unroll
    for (int r = 0; r < R; ++r)
#pragma unroll
        for (int ch = 0; ch < NP; ++ch) {
            __local const float *row = at + ch * PLANE + r * RP;
            float win[WIN];
#pragma unroll
            for (int k = 0; k < WIN; ++k)
                if (k < Q + n - 1)
                    win[k] = row[k];
#pragma unroll
            for (int q = 0; q < Q; ++q) {
                float a = p[r][ch][q];
                a = fma(w.x, win[q], a);
                if (n > 1)
                    a = fma(w.y, win[q + 1], a);
                if (n > 2)
                    a = fma(w.z, win[q + 2], a);
                if (n > 3)
                    a = fma(w.w, win[q + 3], a);
                p[r][ch][q] = a;
            }
        }
}

__kernel __attribute__((reqd_work_group_size(NTH, 1, 1))) void convolve_tiled(
    __global const STORE_T *restrict x,    /* (Nt, Ns, Nv, Nu, NC) */
    __global const STORE_T *restrict wmap, /* (Nt, Ns, Nv, Nu), if HAS_WEIGHT */
    __global const int4 *restrict groups,  /* (G): dt, ds_rel, dv0, du0 */
    __global const int *restrict grows,    /* (G): staged rows */
    __global const int *restrict starts,   /* (G, VB + 1): quad ranges per output view */
    const int ngroups,
    __global const int *restrict quads,    /* (Nq): (dv_rel RP + du_rel) << 2 | (width - 1) */
    __global const float4 *restrict qw,    /* (Nq): weights of du_rel .. du_rel + 3 */
    __global const int2 *restrict sets,    /* (Z): first output view (t0, s0) of each work-group row */
    const int Nt, const int Ns, const int Nv, const int Nu,
    __global const float *restrict btab,   /* HOST_WEIGHT: the prefix tables, concatenated */
    __global const int4 *restrict bboxes,  /* HOST_WEIGHT: (Z): dv0, du0, bnv, bnu of each set's table */
    __global const int *restrict boffs,    /* HOST_WEIGHT: (Z): each table's offset in btab */
    const float min_weight,
    __global float *restrict out,          /* (Z VB, Nv, Nu, NC) */
    __global float *restrict wout)         /* (Z VB, Nv, Nu) */
{
    __local float tile[NP * PLANE];
    __local int lq[QL + 1]; /* one more: the read-ahead past a view's last quad needs no test */
    __local float4 lw[QL + 1];
    const int lid = get_local_id(0);
    const int lane = lid % TW, sw = lid / TW;
    const int tx = lid % NTU, ty = lid / NTU;
    const int u_t = get_group_id(0) * TU, v_t = get_group_id(1) * TV;
    const int z = get_group_id(2);
    const int2 first = sets[z];
    const long view_px = (long)Nv * Nu;
    /* where each float this lane stages lands in a staged row, the same for every group: its
     * column and plane (the floats of a row in global memory interleave the channels) */
    int scol[KF], soff[KF];
#pragma unroll
    for (int k = 0; k < KF; ++k) {
        const int f = lane + TW * k;
        scol[k] = f / NC;
        soff[k] = (f - scol[k] * NC) * PLANE + scol[k];
    }
    /* this work-item's first sample in a staged plane: a quad adds its own offset */
    const int tbase = ty * R * RP + tx * Q;

    float s[VB][R][NP][Q], c[VB][R][NP][Q], p[VB][R][NP][Q];
#pragma unroll
    for (int j = 0; j < VB; ++j)
#pragma unroll
        for (int r = 0; r < R; ++r)
#pragma unroll
            for (int q = 0; q < Q; ++q)
#pragma unroll
                for (int ch = 0; ch < NP; ++ch)
                    s[j][r][ch][q] = c[j][r][ch][q] = p[j][r][ch][q] = 0.0f;
    int in_block = 0;

    /* the next group's descriptor is read while this one is staged and applied */
    int4 gi_next = groups[0];
    int rows_next = grows[0], st_next[VB + 1];
#pragma unroll
    for (int j = 0; j <= VB; ++j)
        st_next[j] = starts[j];
    for (int g = 0; g < ngroups; ++g) {
        const int4 gi = gi_next;
        const int rows = rows_next;
        int st[VB + 1];
#pragma unroll
        for (int j = 0; j <= VB; ++j)
            st[j] = st_next[j];
        if (g + 1 < ngroups) {
            gi_next = groups[g + 1];
            rows_next = grows[g + 1];
#pragma unroll
            for (int j = 0; j <= VB; ++j)
                st_next[j] = starts[(g + 1) * (VB + 1) + j];
        }
        const int tt = first.x + gi.x, ss = first.y + gi.y;
        if ((uint)tt >= (uint)Nt || (uint)ss >= (uint)Ns)
            continue; /* the same for the whole work-group */
        const long vbase = ((long)tt * Ns + ss) * view_px;
        const int v_s = v_t + gi.z, u_s = u_t + gi.w;
        barrier(CLK_LOCAL_MEM_FENCE); /* the last group's reads are done */
        /* the group's quads (at most QL: gpulf.backends.tiles) staged beside its samples:
         * read from local memory they cost no global-memory latency per quad */
        for (int i = lid; i < st[VB] - st[0]; i += NTH) {
            lq[i] = quads[st[0] + i];
            lw[i] = qw[st[0] + i];
        }
        /* Staging: warp `sw` of the work-group stages rows sw, sw + NSW, ...; in a row its lane
         * stages floats lane + TW k (k < KF) of the row's WS NC consecutive floats in global
         * memory (coalesced), all KF loads issued before the first store. */
        const long origin = vbase + (long)v_s * Nu + u_s, gbase = origin * NC;
        /* a group staged wholly inside the image (most of them) needs no bounds checks */
        const int inside = v_s >= 0 && v_s + rows <= Nv && u_s >= 0 && u_s + WS <= Nu;
#if NP > NC
        for (int r = sw; r < rows; r += NSW) {
            const int vin = (uint)(v_s + r) < (uint)Nv;
#pragma unroll
            for (int k = 0; k < KW; ++k) {
                const int col = lane + TW * k;
                if (col < WS) {
                    const int in = vin && (uint)(u_s + col) < (uint)Nu;
#if HAS_WEIGHT
                    tile[NC * PLANE + r * RP + col] = in ? LOAD(wmap, origin + (long)r * Nu + col) : 0.0f;
#else
                    tile[NC * PLANE + r * RP + col] = in ? 1.0f : 0.0f;
#endif
                }
            }
        }
#if HAS_WEIGHT
        barrier(CLK_LOCAL_MEM_FENCE); /* the weights, before the channels multiply by them */
#endif
#endif
#pragma unroll 2 /* two rows' loads in flight */
        for (int r = sw; r < rows; r += NSW) {
            const int vin = (uint)(v_s + r) < (uint)Nv;
            __global const STORE_T *xr = x + (gbase + (long)r * Nu * NC + lane);
            float val[KF];
            if (inside) {
#pragma unroll
                for (int k = 0; k < KF; ++k)
                    val[k] = lane + TW * k < SE ? LOAD(xr, TW * k) : 0.0f;
            } else {
#pragma unroll
                for (int k = 0; k < KF; ++k)
                    val[k] = lane + TW * k < SE && vin && (uint)(u_s + scol[k]) < (uint)Nu ? LOAD(xr, TW * k) : 0.0f;
            }
#pragma unroll
            for (int k = 0; k < KF; ++k)
                if (lane + TW * k < SE) {
#if HAS_WEIGHT
                    val[k] *= tile[NC * PLANE + r * RP + scol[k]];
#endif
                    tile[soff[k] + r * RP] = val[k];
                }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
#pragma unroll
        for (int j = 0; j < VB; ++j) {
            const int q0 = st[j] - st[0], q1 = st[j + 1] - st[0];
            /* the next quad's offset and weights are read while this one is applied */
            int qo_next = lq[q0];
            float4 w_next = lw[q0];
            for (int qi = q0; qi < q1; ++qi) {
                const int qo = qo_next;
                const float4 w = w_next;
                qo_next = lq[qi + 1];
                w_next = lw[qi + 1];
                /* the quad: its offset in a staged plane, dv RP + du, and its width n - 1
                 * (gpulf.backends.tiles.TilePack.plane_offsets), which picks a copy of the code
                 * made for it: the same for the whole work-group */
                __local const float *at = tile + tbase + (qo >> 2);
                switch (qo & 3) {
                case 3: apply_quad(4, at, w, p[j]); break;
                case 2: apply_quad(3, at, w, p[j]); break;
                case 1: apply_quad(2, at, w, p[j]); break;
                default: apply_quad(1, at, w, p[j]);
                }
                if (++in_block == QB) { /* uniform: every work-item counts the same quads */
                    in_block = 0;
#pragma unroll
                    for (int jj = 0; jj < VB; ++jj)
#pragma unroll
                        for (int r = 0; r < R; ++r)
#pragma unroll
                            for (int q = 0; q < Q; ++q)
#pragma unroll
                                for (int ch = 0; ch < NP; ++ch) {
                                    kahan_add(&s[jj][r][ch][q], &c[jj][r][ch][q], p[jj][r][ch][q]);
                                    p[jj][r][ch][q] = 0.0f;
                                }
                }
            }
        }
    }
#pragma unroll
    for (int j = 0; j < VB; ++j) {
        /* no early exits: every loop over the work-item's pixels has a fixed trip count, so
         * its sums stay in registers */
        const int sv = first.y + j;
        const long slot = (long)z * VB + j;
#pragma unroll
        for (int r = 0; r < R; ++r) {
            const int v = v_t + ty * R + r;
#pragma unroll
            for (int q = 0; q < Q; ++q) {
                const int u = u_t + tx * Q + q;
                if (sv >= Ns || v >= Nv || u >= Nu)
                    continue;
                float a[NP];
#pragma unroll
                for (int ch = 0; ch < NP; ++ch) {
                    kahan_add(&s[j][r][ch][q], &c[j][r][ch][q], p[j][r][ch][q]);
                    a[ch] = s[j][r][ch][q];
                }
#if NP > NC
                float b = a[NC];
#else
                /* the in-image rows a0 .. a1 and columns b0 .. b1 of the table's box */
                const int4 bbox = bboxes[z];
                const int a0 = clamp(-v - bbox.x, 0, bbox.z), a1 = clamp(Nv - v - bbox.x, 0, bbox.z);
                const int b0 = clamp(-u - bbox.y, 0, bbox.w), b1 = clamp(Nu - u - bbox.y, 0, bbox.w);
                const int tw = bbox.w + 1;
                __global const float *T = btab + boffs[z];
                float b = (a1 <= a0 || b1 <= b0) ? 0.0f
                    : (T[a1 * tw + b1] - T[a0 * tw + b1]) - (T[a1 * tw + b0] - T[a0 * tw + b0]);
#endif
                const int valid = b > min_weight;
                const long o = (slot * Nv + v) * Nu + u;
#pragma unroll
                for (int ch = 0; ch < NC; ++ch) {
                    float y = valid ? a[ch] / b : 0.0f;
#if CLAMP
                    y = clamp(y, 0.0f, 1.0f);
#endif
                    out[o * NC + ch] = y;
                }
                b = valid ? b : 0.0f;
#if CLAMP
                b = clamp(b, 0.0f, 1.0f);
#endif
                wout[o] = b;
            }
        }
    }
}
