//! Hand-written forward and backward passes of actor and critic over the
//! flat f32 parameter layout ([`crate::networks`]'s table), batch-major.
//!
//! This is the path the workers take: acting (batch 1) and a segment's
//! gradient without building a candle graph, whose per-op overhead
//! dominates at these sizes. candle stays the reference and the model
//! format: the tests check both passes against candle's autograd to 1e-5.
//!
//! The loops are written to vectorize (`wide::f32x8`, FMA): the forward pass
//! as blocks of dot products sharing their loads (4 batch rows × 2 outputs,
//! or 1 row × 8 outputs when acting), the backward pass as two small
//! register-blocked matrix products per layer (weight gradients and input
//! deltas).

use wide::f32x8;

use crate::config::PolicyKind;
use crate::error::AgentError;
use crate::loss::{Batch, LossParts, LossWeights, LN_2PI};
use crate::networks::NetShape;

/// One affine layer's place in the flat vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dense {
    /// Offset of the `n_out × n_in` row-major weights.
    w: usize,
    /// Offset of the `n_out` biases.
    b: usize,
    n_in: usize,
    n_out: usize,
}

/// The flat layout of a [`NetShape`], and the passes over it.
#[derive(Debug, Clone, PartialEq)]
pub struct Kernel {
    actor: Vec<Dense>,
    critic: Vec<Dense>,
    obs: usize,
    act: usize,
    len: usize,
    sigma_min: f64,
    policy: PolicyKind,
}

/// `y[r][j] = Σ_i x[r][i]·w[j][i]` for `R` rows of `x` and `J` rows of `w`
/// (each `n` long): `R·J` independent 8-lane FMA chains that share every
/// load, summed across lanes at the end.
#[inline(always)]
fn dots<const R: usize, const J: usize>(x: [&[f32]; R], w: [&[f32]; J], n: usize) -> [[f32; J]; R] {
    let xc: [&[[f32; 8]]; R] = std::array::from_fn(|r| x[r][..n].as_chunks::<8>().0);
    let wc: [&[[f32; 8]]; J] = std::array::from_fn(|j| w[j][..n].as_chunks::<8>().0);
    let chunks = n / 8;
    let mut acc = [[f32x8::ZERO; J]; R];
    for c in 0..chunks {
        let wv: [f32x8; J] = std::array::from_fn(|j| f32x8::from(wc[j][c]));
        for r in 0..R {
            let xv = f32x8::from(xc[r][c]);
            for j in 0..J {
                acc[r][j] = xv.mul_add(wv[j], acc[r][j]);
            }
        }
    }
    let mut out = [[0.0f32; J]; R];
    for r in 0..R {
        for j in 0..J {
            let mut s = acc[r][j].reduce_add();
            for i in chunks * 8..n {
                s = x[r][i].mul_add(w[j][i], s);
            }
            out[r][j] = s;
        }
    }
    out
}

/// `y[j] = W[j]·x + b[j]`, ReLU'd when `relu`, for the rows of `w` (`N`
/// inputs each, `N` < 8): each the chain of FMAs over its inputs from 0,
/// then the bias, as the lanes of [`Dense::forward`]'s narrow path compute
/// it.
#[inline(always)]
fn narrow_row<const N: usize>(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], relu: bool) {
    let Some(x) = x.first_chunk::<N>() else {
        return;
    };
    for ((w, &b), y) in w.as_chunks::<N>().0.iter().zip(b).zip(y) {
        let mut s = 0.0f32;
        for i in 0..N {
            s = w[i].mul_add(x[i], s);
        }
        let v = s + b;
        *y = if relu { v.max(0.0) } else { v };
    }
}

/// `y[..8] = v`.
#[inline(always)]
fn store(y: &mut [f32], v: f32x8) {
    if let Some(y) = y.first_chunk_mut::<8>() {
        *y = v.to_array();
    }
}

/// `c (m × n) = a (m × k) · b (k × n)`, `b` and `c` row-major, `a` read
/// through `a(row, col)`: blocks of 4 rows × 24, 16 or 8 columns held in
/// registers while `k` runs, each load of `b` shared by the 4 rows, and
/// the last `< 8` columns in 8 lanes padded with 0. The 4 rows' entries of
/// `a` are packed first (`k` × 4, contiguous), so the inner loop only
/// loads, broadcasts and multiplies.
fn gemm(c: &mut [f32], m: usize, n: usize, k: usize, a: impl Fn(usize, usize) -> f32, b: &[f32]) {
    let b = &b[..k * n];
    let mut packed = vec![[0.0f32; MR]; k];
    let mut m0 = 0;
    while m0 < m {
        let rows = (m - m0).min(MR);
        for (kk, p) in packed.iter_mut().enumerate() {
            *p = std::array::from_fn(|i| if i < rows { a(m0 + i, kk) } else { 0.0 });
        }
        let block = Block {
            n,
            m0,
            rows,
            packed: &packed,
        };
        // a full block's 8 lanes lie within the row
        let full = |s: &[f32]| f32x8::from(*s.first_chunk::<8>().unwrap_or(&[0.0; 8]));
        let mut n0 = 0;
        while n0 + 24 <= n {
            block.run::<3>(c, b, n0, 24, full);
            n0 += 24;
        }
        if n0 + 16 <= n {
            block.run::<2>(c, b, n0, 16, full);
            n0 += 16;
        }
        if n0 + 8 <= n {
            block.run::<1>(c, b, n0, 8, full);
            n0 += 8;
        }
        if n0 < n {
            // each entry is the same chain of FMAs over `k` from 0 as in a
            // full block, so it rounds alike
            block.run::<1>(c, b, n0, n - n0, |s| {
                f32x8::from(std::array::from_fn::<f32, 8, _>(|i| {
                    s.get(i).copied().unwrap_or(0.0)
                }))
            });
        }
        m0 += MR;
    }
}

/// Rows of one register block of [`gemm`].
const MR: usize = 4;

/// The rows `m0..m0 + rows` (of [`MR`]) of a [`gemm`] of `n` columns, with
/// their packed entries of `a`.
struct Block<'a> {
    n: usize,
    m0: usize,
    rows: usize,
    packed: &'a [[f32; MR]],
}

impl Block<'_> {
    /// Columns `n0..n0 + width` (`width ≤ 8·NB`): `load` reads 8 lanes of a
    /// row of `b` from the slice starting at a block's column.
    #[inline(always)]
    fn run<const NB: usize>(
        &self,
        c: &mut [f32],
        b: &[f32],
        n0: usize,
        width: usize,
        load: impl Fn(&[f32]) -> f32x8,
    ) {
        let mut acc = [[f32x8::ZERO; NB]; MR];
        for (a4, brow) in self.packed.iter().zip(b.chunks_exact(self.n)) {
            let bv: [f32x8; NB] = std::array::from_fn(|q| load(&brow[n0 + 8 * q..]));
            for (acc, &a) in acc.iter_mut().zip(a4) {
                let av = f32x8::splat(a);
                for q in 0..NB {
                    acc[q] = av.mul_add(bv[q], acc[q]);
                }
            }
        }
        for (i, acc) in acc.iter().enumerate().take(self.rows) {
            let row = &mut c[(self.m0 + i) * self.n + n0..][..width];
            for (out, v) in row.chunks_mut(8).zip(acc) {
                out.copy_from_slice(&v.to_array()[..out.len()]);
            }
        }
    }
}

impl Dense {
    /// `y = W x + b` for `n` rows of `x` (`n × n_in`) into `y` (`n ×
    /// n_out`), ReLU'd when `relu`: blocks of 4 rows × 2 outputs (a batch),
    /// then single rows against 8 outputs at a time (acting); an input
    /// narrower than 8 (the observation) as plain products for one row and
    /// 8 outputs in the lanes for several. Every path computes an entry
    /// with the same operations in the same order, so a row of a batch is
    /// bit for bit that row alone (`rollout`'s lockstep test).
    fn forward(&self, p: &[f32], x: &[f32], n: usize, y: &mut [f32], relu: bool) {
        let (ni, no) = (self.n_in, self.n_out);
        let w = |j: usize| &p[self.w + j * ni..self.w + (j + 1) * ni];
        let xr = |r: usize| &x[r * ni..(r + 1) * ni];
        let put = |y: &mut [f32], r: usize, j: usize, v: f32| {
            let v = v + p[self.b + j];
            y[r * no + j] = if relu { v.max(0.0) } else { v };
        };
        if ni < 8 {
            // a narrow input (the observation): 8 outputs in the lanes, each
            // the chain of FMAs over its inputs from 0 that a plain product
            // gives; an 8-output block's weights are gathered once for all
            // rows
            let mut j = 0;
            while n >= 2 && j + 8 <= no {
                // lane k of wv[i] is W[j + k][i]
                let mut t = [[0.0f32; 8]; 8];
                let blk = &p[self.w + j * ni..self.w + (j + 8) * ni];
                for (k, row) in blk.chunks_exact(ni).enumerate() {
                    for (t, &v) in t.iter_mut().zip(row) {
                        t[k & 7] = v;
                    }
                }
                let wv: [f32x8; 8] = t.map(f32x8::from);
                let (bc, _) = p[self.b + j..self.b + j + 8].as_chunks::<8>();
                let bv = f32x8::from(bc[0]);
                for r in 0..n {
                    let mut s = f32x8::ZERO;
                    for (wv, &x) in wv.iter().zip(xr(r)) {
                        s = wv.mul_add(f32x8::splat(x), s);
                    }
                    let v = s + bv;
                    let v = if relu { v.max(f32x8::ZERO) } else { v };
                    store(&mut y[r * no + j..r * no + j + 8], v);
                }
                j += 8;
            }
            // the outputs left (all of them for one row): plain products,
            // unrolled for the input's width
            let (wl, bl) = (
                &p[self.w + j * ni..self.w + no * ni],
                &p[self.b + j..self.b + no],
            );
            for r in 0..n {
                let (x, y) = (xr(r), &mut y[r * no + j..(r + 1) * no]);
                match ni {
                    1 => narrow_row::<1>(wl, bl, x, y, relu),
                    2 => narrow_row::<2>(wl, bl, x, y, relu),
                    3 => narrow_row::<3>(wl, bl, x, y, relu),
                    4 => narrow_row::<4>(wl, bl, x, y, relu),
                    5 => narrow_row::<5>(wl, bl, x, y, relu),
                    6 => narrow_row::<6>(wl, bl, x, y, relu),
                    _ => narrow_row::<7>(wl, bl, x, y, relu),
                }
            }
            return;
        }
        let mut put = |r: usize, j: usize, v: f32| put(y, r, j, v);
        let mut r = 0;
        while r + 4 <= n {
            let rows = [xr(r), xr(r + 1), xr(r + 2), xr(r + 3)];
            let mut j = 0;
            while j + 2 <= no {
                let d = dots::<4, 2>(rows, [w(j), w(j + 1)], ni);
                for (i, row) in d.iter().enumerate() {
                    put(r + i, j, row[0]);
                    put(r + i, j + 1, row[1]);
                }
                j += 2;
            }
            if j < no {
                let d = dots::<4, 1>(rows, [w(j)], ni);
                for (i, row) in d.iter().enumerate() {
                    put(r + i, j, row[0]);
                }
            }
            r += 4;
        }
        while r < n {
            let mut j = 0;
            while j + 8 <= no {
                let ws = [
                    w(j),
                    w(j + 1),
                    w(j + 2),
                    w(j + 3),
                    w(j + 4),
                    w(j + 5),
                    w(j + 6),
                    w(j + 7),
                ];
                let d = dots::<1, 8>([xr(r)], ws, ni);
                for (k, &v) in d[0].iter().enumerate() {
                    put(r, j + k, v);
                }
                j += 8;
            }
            while j < no {
                put(r, j, dots::<1, 1>([xr(r)], [w(j)], ni)[0][0]);
                j += 1;
            }
            r += 1;
        }
    }

    /// Writes this layer's weight and bias gradients for output deltas `d`
    /// (`n × n_out`) at inputs `x` into `g`, and, when `dx` is given, the
    /// deltas of the inputs (`n × n_in`), masked where the input (a ReLU's
    /// output) is 0.
    fn backward(
        &self,
        p: &[f32],
        g: &mut [f32],
        x: &[f32],
        d: &[f32],
        n: usize,
        dx: Option<&mut [f32]>,
    ) {
        let (ni, no) = (self.n_in, self.n_out);
        // dW (no × ni) = dᵀ (no × n) · x (n × ni)
        gemm(
            &mut g[self.w..self.w + no * ni],
            no,
            ni,
            n,
            |j, r| d[r * no + j],
            &x[..n * ni],
        );
        for j in 0..no {
            g[self.b + j] = (0..n).map(|r| d[r * no + j]).sum::<f32>();
        }
        if let Some(dx) = dx {
            // dx (n × ni) = d (n × no) · W (no × ni), then the ReLU's mask
            gemm(
                &mut dx[..n * ni],
                n,
                ni,
                no,
                |r, j| d[r * no + j],
                &p[self.w..self.w + no * ni],
            );
            // the ReLU's mask, and deltas too small to matter flushed to 0
            // (subnormal ones would slow every later product tenfold)
            for (dx, &x) in dx[..n * ni].iter_mut().zip(&x[..n * ni]) {
                if x <= 0.0 || dx.abs() < 1e-30 {
                    *dx = 0.0;
                }
            }
        }
    }
}

/// Lane `k` is `acc[k].reduce_add()`, bit for bit: `wide`'s tree
/// `((a0 + a4) + (a2 + a6)) + ((a1 + a5) + (a3 + a7))`, taken for 8
/// accumulators at once by transposing shuffles (21 instructions in place
/// of 8 horizontal sums of 6).
#[inline(always)]
fn reduce8(acc: [f32x8; 8]) -> f32x8 {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    {
        use safe_arch::{add_m256, m256, permute2z_m256, shuffle_m256};
        let a: [m256; 8] = acc.map(|v| m256::from_array(v.to_array()));
        // [lo(x) + hi(x) | lo(y) + hi(y)]: each accumulator's a_i + a_{i+4}
        let halves =
            |x: m256, y: m256| add_m256(permute2z_m256::<0x20>(x, y), permute2z_m256::<0x31>(x, y));
        let (p04, p15, p26, p37) = (
            halves(a[0], a[4]),
            halves(a[1], a[5]),
            halves(a[2], a[6]),
            halves(a[3], a[7]),
        );
        // per 128-bit lane [q0 + q2, q1 + q3] of x, then of y
        let pairs = |x: m256, y: m256| {
            add_m256(
                shuffle_m256::<0b01_00_01_00>(x, y),
                shuffle_m256::<0b11_10_11_10>(x, y),
            )
        };
        let (r0145, r2367) = (pairs(p04, p15), pairs(p26, p37));
        let s = add_m256(
            shuffle_m256::<0b10_00_10_00>(r0145, r2367),
            shuffle_m256::<0b11_01_11_01>(r0145, r2367),
        );
        f32x8::from(s.to_array())
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
    {
        f32x8::from(acc.map(f32x8::reduce_add))
    }
}

/// Asks for the cache line holding `v` ahead of its use (a no-op off x86-64).
#[inline(always)]
fn prefetch(v: Option<&f32x8>) {
    #[cfg(target_arch = "x86_64")]
    if let Some(v) = v {
        safe_arch::prefetch_t0(v);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = v;
}

/// One actor layer rearranged for a single row ([`Panels`]).
#[derive(Debug, Clone, PartialEq)]
struct Panel {
    /// Per block of 8 outputs (rows past `n_out` are 0), in vectors whose
    /// lane `k` is the block's row `k`, but for the chunks: `chunks` × the 8
    /// rows' 8 inputs (row by row), then one vector per input past the
    /// chunks, then the biases. Vectors, so that no load splits a cache
    /// line.
    data: Vec<f32x8>,
    n_in: usize,
    n_out: usize,
}

impl Panel {
    fn chunks(&self) -> usize {
        self.n_in / 8
    }

    /// Vectors per block.
    fn block_len(&self) -> usize {
        self.chunks() * 8 + self.n_in % 8 + 1
    }

    fn pack(l: &Dense, p: &[f32]) -> Self {
        let (ni, no) = (l.n_in, l.n_out);
        let chunks = ni / 8;
        let (w, b) = (&p[l.w..l.w + no * ni], &p[l.b..l.b + no]);
        let zero = vec![0.0f32; ni];
        let mut data = Vec::with_capacity(no.div_ceil(8) * (chunks * 8 + ni % 8 + 1));
        for j0 in (0..no).step_by(8) {
            // the block's 8 rows, those past the last output 0
            let rows: [&[f32]; 8] =
                std::array::from_fn(|k| w.get((j0 + k) * ni..(j0 + k + 1) * ni).unwrap_or(&zero));
            let rows8 = rows.map(|row| row.as_chunks::<8>().0);
            for c in 0..chunks {
                data.extend(rows8.iter().map(|row| f32x8::from(row[c])));
            }
            for t in 8 * chunks..ni {
                data.push(f32x8::from(rows.map(|row| row[t])));
            }
            data.push(f32x8::from(std::array::from_fn::<f32, 8, _>(|k| {
                b.get(j0 + k).copied().unwrap_or(0.0)
            })));
        }
        Self {
            data,
            n_in: ni,
            n_out: no,
        }
    }

    /// `y = W x + b` for one row `x`, ReLU'd when `relu`: each output the
    /// chain [`Dense::forward`] computes (8-lane sums over the chunks, their
    /// tree, the inputs left one by one, the bias), 8 outputs in the lanes,
    /// the weights read as one stream with its lines asked for 512 bytes
    /// ahead.
    fn forward(&self, x: &[f32], y: &mut [f32], relu: bool) {
        let chunks = self.chunks();
        let xc = x[..8 * chunks].as_chunks::<8>().0;
        let xt = &x[8 * chunks..self.n_in];
        let len = self.block_len();
        for (bi, block) in self.data.chunks_exact(len).enumerate() {
            let (body, rest) = block.split_at(chunks * 8);
            let (tw, bias) = rest.split_at(rest.len() - 1);
            let mut acc = [f32x8::ZERO; 8];
            let at = bi * len;
            for (c, (w, xv)) in body.as_chunks::<8>().0.iter().zip(xc).enumerate() {
                // 4 cache lines per chunk, 2 chunks ahead
                let ahead = at + 8 * c + 16;
                for line in 0..4 {
                    prefetch(self.data.get(ahead + 2 * line));
                }
                let xv = f32x8::from(*xv);
                for (acc, &w) in acc.iter_mut().zip(w) {
                    *acc = xv.mul_add(w, *acc);
                }
            }
            let mut s = reduce8(acc);
            for (&w, &x) in tw.iter().zip(xt) {
                s = f32x8::splat(x).mul_add(w, s);
            }
            let v = s + bias.first().copied().unwrap_or(f32x8::ZERO);
            let v = if relu { v.max(f32x8::ZERO) } else { v };
            let out = &mut y[8 * bi..(8 * bi + 8).min(self.n_out)];
            out.copy_from_slice(&v.to_array()[..out.len()]);
        }
    }
}

/// The actor's weights rearranged for acting on one observation at a time
/// ([`Kernel::pack_actor`]): per block of 8 outputs, the 8 rows' weights
/// interleaved chunk by chunk, so that a row's pass reads one stream and
/// sums 8 outputs at once. Every output is computed with the operations of
/// the unpacked pass in their order, so both give the same bits.
#[derive(Debug, Clone, PartialEq)]
pub struct Panels {
    layers: Vec<Panel>,
}

/// Activations of one network for a batch: the input, then every layer's
/// output (the last one linear).
#[derive(Debug, Default, Clone)]
struct Acts(Vec<Vec<f32>>);

fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `log(1 − tanh² x) = 2·(ln 2 − x − softplus(−2x))`, stable for any `x`.
pub(crate) fn ln_one_minus_tanh_sq(x: f64) -> f64 {
    2.0 * (std::f64::consts::LN_2 - x - softplus(-2.0 * x))
}

fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

impl Kernel {
    /// The layout of `shape` with the σ floor `sigma_min`, for the
    /// distribution `policy`.
    pub fn new(shape: &NetShape, sigma_min: f64, policy: PolicyKind) -> Self {
        let mut off = 0usize;
        let mut net = |head_out: usize| {
            let mut v = Vec::new();
            let mut fan = shape.obs_dim;
            for &h in shape.hidden.iter().chain(std::iter::once(&head_out)) {
                v.push(Dense {
                    w: off,
                    b: off + h * fan,
                    n_in: fan,
                    n_out: h,
                });
                off += h * fan + h;
                fan = h;
            }
            v
        };
        let actor = net(2 * shape.act_dim);
        let critic = net(1);
        Self {
            actor,
            critic,
            obs: shape.obs_dim,
            act: shape.act_dim,
            len: off,
            sigma_min,
            policy,
        }
    }

    /// Number of parameters the flat vector must hold.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are none (never, for a valid shape).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn check(&self, p: &[f32], obs: &[f64], n: usize) -> Result<(), AgentError> {
        self.check_weights(p)?;
        self.check_obs(obs, n)
    }

    fn check_weights(&self, p: &[f32]) -> Result<(), AgentError> {
        if p.len() != self.len {
            return Err(AgentError::Length {
                what: "weight vector",
                got: p.len(),
                expected: self.len,
            });
        }
        Ok(())
    }

    fn check_obs(&self, obs: &[f64], n: usize) -> Result<(), AgentError> {
        if n == 0 || obs.len() != n * self.obs {
            return Err(AgentError::Shape(format!(
                "observation batch has {} numbers, expected {n} × {} (n > 0)",
                obs.len(),
                self.obs
            )));
        }
        Ok(())
    }

    fn forward(layers: &[Dense], p: &[f32], x: Vec<f32>, n: usize) -> Acts {
        let mut acts = Vec::with_capacity(layers.len() + 1);
        acts.push(x);
        let last = layers.len() - 1;
        for (k, l) in layers.iter().enumerate() {
            let mut y = vec![0.0f32; n * l.n_out];
            l.forward(p, &acts[k], n, &mut y, k < last);
            acts.push(y);
        }
        Acts(acts)
    }

    fn backward(layers: &[Dense], p: &[f32], g: &mut [f32], acts: &Acts, top: Vec<f32>, n: usize) {
        let mut d = top;
        for k in (0..layers.len()).rev() {
            let l = &layers[k];
            if k == 0 {
                l.backward(p, g, &acts.0[k], &d, n, None);
            } else {
                let mut dx = vec![0.0f32; n * l.n_in];
                l.backward(p, g, &acts.0[k], &d, n, Some(&mut dx));
                d = dx;
            }
        }
    }

    fn input(obs: &[f64]) -> Vec<f32> {
        obs.iter().map(|&v| v as f32).collect()
    }

    /// `(μ, σ)` of `n` observations (`n × obs` row-major), each `n × act`:
    /// the same function as [`crate::networks::Net::actor`].
    pub fn actor(
        &self,
        p: &[f32],
        obs: &[f64],
        n: usize,
    ) -> Result<(Vec<f64>, Vec<f64>), AgentError> {
        self.check(p, obs, n)?;
        let acts = Self::forward(&self.actor, p, Self::input(obs), n);
        Ok(self.heads(acts.0.last().map(Vec::as_slice).unwrap_or(&[]), n))
    }

    /// The actor's weights in `p` rearranged for [`Kernel::actor_packed`].
    pub fn pack_actor(&self, p: &[f32]) -> Result<Panels, AgentError> {
        self.check_weights(p)?;
        Ok(Panels {
            layers: self.actor.iter().map(|l| Panel::pack(l, p)).collect(),
        })
    }

    /// `(μ, σ)` of one observation from the packed actor: bit for bit
    /// [`Kernel::actor`] at the weights `panels` were packed from.
    pub fn actor_packed(
        &self,
        panels: &Panels,
        obs: &[f64],
    ) -> Result<(Vec<f64>, Vec<f64>), AgentError> {
        let fits = panels.layers.len() == self.actor.len()
            && panels
                .layers
                .iter()
                .zip(&self.actor)
                .all(|(a, b)| (a.n_in, a.n_out) == (b.n_in, b.n_out));
        if !fits {
            return Err(AgentError::Shape(
                "the packed actor was made for another network shape".into(),
            ));
        }
        self.check_obs(obs, 1)?;
        let mut x = Self::input(obs);
        let last = panels.layers.len() - 1;
        for (k, l) in panels.layers.iter().enumerate() {
            let mut y = vec![0.0f32; l.n_out];
            l.forward(&x, &mut y, k < last);
            x = y;
        }
        Ok(self.heads(&x, 1))
    }

    /// μ of a head output `m`: `tanh m` for the paper's Gaussian, `m` for
    /// the squashed and the clipped one.
    fn mean(&self, m: f64) -> f64 {
        match self.policy {
            PolicyKind::Gaussian => m.tanh(),
            PolicyKind::Squashed | PolicyKind::Clipped => m,
        }
    }

    /// `(μ, σ)` of the actor's last layer for `n` rows.
    fn heads(&self, out: &[f32], n: usize) -> (Vec<f64>, Vec<f64>) {
        let a = self.act;
        let mut mu = Vec::with_capacity(n * a);
        let mut sigma = Vec::with_capacity(n * a);
        for row in out.chunks_exact(2 * a).take(n) {
            mu.extend(row[..a].iter().map(|&v| self.mean(f64::from(v))));
            sigma.extend(
                row[a..]
                    .iter()
                    .map(|&v| softplus(f64::from(v)) + self.sigma_min),
            );
        }
        (mu, sigma)
    }

    /// The critic's `V` of `n` observations.
    pub fn critic(&self, p: &[f32], obs: &[f64], n: usize) -> Result<Vec<f64>, AgentError> {
        self.check(p, obs, n)?;
        let acts = Self::forward(&self.critic, p, Self::input(obs), n);
        Ok(acts
            .0
            .last()
            .map(|v| v.iter().map(|&x| f64::from(x)).collect())
            .unwrap_or_default())
    }

    /// The gradient of `policy·P − entropy·H + critic·C` (the function
    /// [`crate::loss::gradient_f64`] takes through candle) at weights `p`,
    /// written into `grad` (overwritten), with the loss terms.
    pub fn gradient(
        &self,
        p: &[f32],
        b: &Batch,
        w: LossWeights,
        grad: &mut [f32],
    ) -> Result<LossParts, AgentError> {
        let n = b.len();
        self.check(p, &b.obs, n)?;
        let a = self.act;
        if b.actions.len() != n * a {
            return Err(AgentError::Shape(format!(
                "batch has {} action numbers, expected {n} × {a}",
                b.actions.len()
            )));
        }
        if grad.len() != self.len {
            return Err(AgentError::Length {
                what: "gradient buffer",
                got: grad.len(),
                expected: self.len,
            });
        }
        // every parameter's entry is written once, by its layer's backward
        let x = Self::input(&b.obs);
        let actor = Self::forward(&self.actor, p, x.clone(), n);
        let critic = Self::forward(&self.critic, p, x, n);
        let out = actor.0.last().map(Vec::as_slice).unwrap_or(&[]);
        let v = critic.0.last().map(Vec::as_slice).unwrap_or(&[]);
        let mut d_out = vec![0.0f32; n * 2 * a];
        let mut d_v = vec![0.0f32; n];
        let (mut policy, mut entropy, mut crit, mut adv_sum) = (0.0, 0.0, 0.0, 0.0);
        for r in 0..n {
            let diff = b.returns[r] - f64::from(v[r]);
            let adv = diff;
            adv_sum += adv;
            crit += diff * diff;
            d_v[r] = (-2.0 * w.critic * diff) as f32;
            let row = &out[r * 2 * a..(r + 1) * 2 * a];
            let mut logp = 0.0;
            for k in 0..a {
                let (om, os) = (f64::from(row[k]), f64::from(row[a + k]));
                let mu = self.mean(om);
                let sigma = softplus(os) + self.sigma_min;
                let u = b.actions[r * a + k];
                let z = (u - mu) / sigma;
                let ln_s = sigma.ln();
                logp += -0.5 * z * z - ln_s - 0.5 * LN_2PI;
                entropy += ln_s + 0.5 + 0.5 * LN_2PI;
                // ∂L/∂μ and ∂L/∂σ of the Gaussian terms
                let mut d_mu = -w.policy * adv * z / sigma;
                let mut d_sigma = -w.policy * adv * (z * z - 1.0) / sigma - w.entropy / sigma;
                let d_om = match self.policy {
                    // through tanh
                    PolicyKind::Gaussian => d_mu * (1.0 - mu * mu),
                    PolicyKind::Clipped => d_mu,
                    PolicyKind::Squashed => {
                        // the change of variables: log π(a) = log N(u) −
                        // log(1 − tanh² u), whose last term has no weight
                        // in it; the entropy's E[log(1 − tanh² u)] is taken
                        // at u = μ + σ·z with z held (reparameterised)
                        let jac = ln_one_minus_tanh_sq(u);
                        logp -= jac;
                        entropy += jac;
                        let t = u.tanh();
                        d_mu += 2.0 * w.entropy * t;
                        d_sigma += 2.0 * w.entropy * t * z;
                        d_mu
                    }
                };
                d_out[r * 2 * a + k] = (d_om + w.bound_slope(om)) as f32;
                d_out[r * 2 * a + a + k] = (d_sigma * sigmoid(os)) as f32;
            }
            policy += -logp * adv;
        }
        Self::backward(&self.actor, p, grad, &actor, d_out, n);
        Self::backward(&self.critic, p, grad, &critic, d_v, n);
        Ok(LossParts {
            policy,
            entropy,
            critic: crit,
            mean_advantage: adv_sum / n as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use candle_core::DType;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::loss;
    use crate::networks::{Init, Net};

    /// A random net (f32 weights) and the same weights in an f64 candle net.
    fn nets(hidden: &[usize], obs: usize, act: usize, seed: u64) -> (Net, Net, Kernel) {
        nets_of(hidden, obs, act, seed, PolicyKind::Gaussian)
    }

    /// [`nets`] for the distribution `policy`.
    fn nets_of(
        hidden: &[usize],
        obs: usize,
        act: usize,
        seed: u64,
        policy: PolicyKind,
    ) -> (Net, Net, Kernel) {
        let shape = NetShape {
            obs_dim: obs,
            act_dim: act,
            hidden: hidden.to_vec(),
        };
        let init = Init {
            seed,
            mu_scale: 1.0,
            sigma_init: 0.3,
            sigma_min: 0.01,
            policy,
        };
        let f32net = Net::new(shape.clone(), init, DType::F32).unwrap();
        // biases away from 0, so that ReLUs are not all on or all off
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let mut w = f32net.weights().unwrap();
        for x in w.iter_mut() {
            *x += rng.random_range(-0.05..0.05);
        }
        f32net.set_weights(&w).unwrap();
        let f64net = Net::new(shape.clone(), init, DType::F64).unwrap();
        f64net.set_weights(&w).unwrap();
        (f32net, f64net, Kernel::new(&shape, 0.01, policy))
    }

    fn batch(k: &Kernel, n: usize, rng: &mut ChaCha8Rng) -> Batch {
        Batch {
            obs: (0..n * k.obs)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect(),
            actions: (0..n * k.act)
                .map(|_| rng.random_range(-1.2..1.2))
                .collect(),
            returns: (0..n).map(|_| rng.random_range(-1.0..3.0)).collect(),
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn the_gradient_matches_candles_autograd_to_1e_5() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let cases: &[(&[usize], usize, usize, usize)] = &[
            (&[300, 200], 3, 2, 10),
            (&[300, 200], 3, 3, 1),
            (&[300, 200], 2, 2, 37),
            (&[7, 5], 3, 2, 4),
            (&[16], 2, 3, 9),
            (&[33, 17, 9], 3, 2, 50),
        ];
        let kinds = [
            PolicyKind::Gaussian,
            PolicyKind::Squashed,
            PolicyKind::Clipped,
        ];
        for (case, &(hidden, obs, act, n)) in cases.iter().enumerate() {
            for kind in kinds {
                let (f32net, f64net, k) = nets_of(hidden, obs, act, case as u64 + 11, kind);
                let p = f32net.weights().unwrap();
                for round in 0..3 {
                    let b = batch(&k, n, &mut rng);
                    // the penalty on in one round of each case, from a bound
                    // that some pre-squash means cross
                    let w = LossWeights {
                        policy: rng.random_range(0.5..1.5),
                        entropy: rng.random_range(0.0..0.1),
                        critic: rng.random_range(0.1..1.0),
                        mu_penalty: if round == 1 {
                            rng.random_range(0.5..5.0)
                        } else {
                            0.0
                        },
                        mu_bound: rng.random_range(0.0..0.3),
                    };
                    let (reference, parts) = loss::gradient_f64(&f64net, &b, w).unwrap();
                    let mut g = vec![f32::NAN; k.len()];
                    let mine = k.gradient(&p, &b, w, &mut g).unwrap();
                    assert_eq!(g.len(), reference.len());
                    let scale = reference.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                    assert!(scale > 1e-3, "case {case}: a degenerate gradient");
                    for (i, (&x, &y)) in g.iter().zip(&reference).enumerate() {
                        assert!(
                        (f64::from(x) - y).abs() <= 1e-5 * scale.max(1.0),
                        "case {case} {kind:?} {hidden:?} n {n}: parameter {i}: kernel {x}, candle {y} (max |g| {scale})"
                    );
                    }
                    for (name, a, c) in [
                        ("policy", mine.policy, parts.policy),
                        ("entropy", mine.entropy, parts.entropy),
                        ("critic", mine.critic, parts.critic),
                        ("advantage", mine.mean_advantage, parts.mean_advantage),
                    ] {
                        assert!(close(a, c, 1e-5), "case {case} {kind:?}: {name} {a} vs {c}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_gradient_matches_finite_differences_of_the_loss() {
        // an f64 candle net as the function, the kernel's f32 gradient as
        // its slope: central differences on a few parameters of each layer
        let (f32net, f64net, k) = nets(&[12, 8], 3, 2, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let b = batch(&k, 6, &mut rng);
        let w = LossWeights {
            policy: 1.0,
            entropy: 0.05,
            critic: 0.5,
            mu_penalty: 0.0,
            mu_bound: 0.0,
        };
        let p = f32net.weights().unwrap();
        let mut g = vec![0.0f32; k.len()];
        k.gradient(&p, &b, w, &mut g).unwrap();
        let base: Vec<f64> = p.iter().map(|&x| f64::from(x)).collect();
        // the advantage is held fixed in the policy term: differentiate the
        // loss with the advantages of the base weights
        let total = |q: &[f64], adv: &[f64]| {
            f64net.set_weights_f64(q).unwrap();
            let x = f64net.batch(&b.obs, b.len()).unwrap();
            let (mu, sigma) = f64net.actor(&x).unwrap();
            let v = f64net.critic(&x).unwrap().to_vec1::<f64>().unwrap();
            let mu = mu.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let sigma = sigma.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let mut l = 0.0;
            for r in 0..b.len() {
                let diff = b.returns[r] - v[r];
                l += w.critic * diff * diff;
                for a in 0..k.act {
                    let i = r * k.act + a;
                    let z = (b.actions[i] - mu[i]) / sigma[i];
                    let logp = -0.5 * z * z - sigma[i].ln() - 0.5 * LN_2PI;
                    l -= w.policy * logp * adv[r];
                    l -= w.entropy * (sigma[i].ln() + 0.5 + 0.5 * LN_2PI);
                }
            }
            l
        };
        f64net.set_weights_f64(&base).unwrap();
        let x = f64net.batch(&b.obs, b.len()).unwrap();
        let v0 = f64net.critic(&x).unwrap().to_vec1::<f64>().unwrap();
        let adv: Vec<f64> = b.returns.iter().zip(&v0).map(|(r, v)| r - v).collect();
        let h = 1e-6;
        let mut checked = 0;
        for i in (0..k.len()).step_by(7) {
            let mut q = base.clone();
            q[i] += h;
            let up = total(&q, &adv);
            q[i] -= 2.0 * h;
            let down = total(&q, &adv);
            let fd = (up - down) / (2.0 * h);
            assert!(
                (fd - f64::from(g[i])).abs() <= 1e-4 * (1.0 + fd.abs()),
                "parameter {i}: finite difference {fd}, kernel {}",
                g[i]
            );
            checked += 1;
        }
        assert!(checked > 40);
    }

    #[test]
    fn acting_and_the_critic_match_candle() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for (seed, hidden) in [(1u64, vec![300, 200]), (2, vec![5]), (3, vec![40, 30, 20])] {
            let (f32net, f64net, k) = nets(&hidden, 3, 2, seed);
            let p = f32net.weights().unwrap();
            let n = 5;
            let b = batch(&k, n, &mut rng);
            let (mu, sigma) = k.actor(&p, &b.obs, n).unwrap();
            let v = k.critic(&p, &b.obs, n).unwrap();
            let x = f64net.batch(&b.obs, n).unwrap();
            let (cm, cs) = f64net.actor(&x).unwrap();
            let cm = cm.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let cs = cs.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let cv = f64net.critic(&x).unwrap().to_vec1::<f64>().unwrap();
            for (a, c) in mu
                .iter()
                .zip(&cm)
                .chain(sigma.iter().zip(&cs))
                .chain(v.iter().zip(&cv))
            {
                assert!(close(*a, *c, 1e-5), "{hidden:?}: kernel {a}, candle {c}");
            }
        }
    }

    #[test]
    fn bad_shapes_are_errors() {
        let (f32net, _, k) = nets(&[4], 3, 2, 1);
        let p = f32net.weights().unwrap();
        assert!(k.actor(&p[1..], &[0.0; 3], 1).is_err());
        assert!(k.actor(&p, &[0.0; 4], 1).is_err());
        assert!(k.actor(&p, &[], 0).is_err());
        let b = Batch {
            obs: vec![0.0; 3],
            actions: vec![0.0; 3],
            returns: vec![0.0],
        };
        let w = LossWeights {
            policy: 1.0,
            entropy: 0.0,
            critic: 1.0,
            mu_penalty: 0.0,
            mu_bound: 0.0,
        };
        let mut g = vec![0.0; k.len()];
        assert!(
            k.gradient(&p, &b, w, &mut g).is_err(),
            "3 action numbers for act 2"
        );
        let mut short = vec![0.0; k.len() - 1];
        let b = Batch {
            actions: vec![0.0; 2],
            ..b
        };
        assert!(k.gradient(&p, &b, w, &mut short).is_err());
        assert!(k.gradient(&p, &b, w, &mut g).is_ok());
    }

    #[test]
    fn the_transposed_sum_is_each_accumulators_own_bit_for_bit() {
        // magnitudes far apart, so that any other order of the additions
        // rounds differently
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut differs = 0;
        for _ in 0..2000 {
            let acc: [f32x8; 8] = std::array::from_fn(|_| {
                f32x8::from(std::array::from_fn::<f32, 8, _>(|_| {
                    let e = rng.random_range(-20..20);
                    rng.random_range(-1.0f32..1.0) * 2f32.powi(e)
                }))
            });
            let got = reduce8(acc).to_array();
            for (k, a) in acc.iter().enumerate() {
                assert_eq!(
                    got[k].to_bits(),
                    a.reduce_add().to_bits(),
                    "lane {k} of {acc:?}"
                );
                let l = a.to_array();
                let seq = l.iter().fold(0.0f32, |s, &x| s + x);
                differs += usize::from(seq.to_bits() != got[k].to_bits());
            }
        }
        // the check above can tell trees apart: a left-to-right sum differs
        assert!(
            differs > 1000,
            "only {differs} of 16000 sums depend on the order"
        );
    }

    #[test]
    fn the_packed_actor_gives_the_unpacked_bits() {
        // wide and narrow inputs, outputs not a multiple of 8, inputs a
        // multiple of 8 (no tail) and not
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let cases: &[(&[usize], usize, usize)] = &[
            (&[300, 200], 3, 2),
            (&[300, 200], 3, 3),
            (&[16, 24], 2, 2),
            (&[5], 3, 2),
            (&[33, 17, 9], 7, 1),
            (&[8], 8, 4),
            (&[12], 11, 2),
        ];
        for (case, &(hidden, obs, act)) in cases.iter().enumerate() {
            let (f32net, _, k) = nets(hidden, obs, act, case as u64 + 40);
            let p = f32net.weights().unwrap();
            let panels = k.pack_actor(&p).unwrap();
            for _ in 0..20 {
                let b = batch(&k, 1, &mut rng);
                let (mu, sigma) = k.actor(&p, &b.obs, 1).unwrap();
                let (pm, ps) = k.actor_packed(&panels, &b.obs).unwrap();
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&pm), bits(&mu), "case {case} {hidden:?}: μ");
                assert_eq!(bits(&ps), bits(&sigma), "case {case} {hidden:?}: σ");
            }
        }
    }

    #[test]
    fn a_packed_actor_of_another_shape_or_length_is_an_error() {
        let (n1, _, k1) = nets(&[6], 3, 2, 1);
        let (n2, _, k2) = nets(&[7], 3, 2, 1);
        let p1 = n1.weights().unwrap();
        assert!(k1.pack_actor(&p1[1..]).is_err());
        let other = k2.pack_actor(&n2.weights().unwrap()).unwrap();
        assert!(k1.actor_packed(&other, &[0.0; 3]).is_err());
        let mine = k1.pack_actor(&p1).unwrap();
        assert!(k1.actor_packed(&mine, &[0.0; 4]).is_err());
        assert!(k1.actor_packed(&mine, &[0.0; 3]).is_ok());
    }
}
