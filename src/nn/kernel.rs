//! The one matrix-multiply kernel behind every linear layer, forward and
//! backward: `out[i, j] = init[j] + a[i,0]*b[0,j] + a[i,1]*b[1,j] + ...`.
//!
//! Why it gives the same bits on every CPU (see docs/determinism.md):
//! each output element is one accumulator that starts at `init` and takes
//! `acc = acc + a*b` for k = 0, 1, 2, ... in that order, with the multiply and
//! the add as two separately rounded IEEE operations (Rust never fuses them;
//! `mul_add` is never called and `fma` is never enabled). Vectorisation runs
//! across output columns j, i.e. across independent accumulators, so SSE2,
//! AVX2 and AVX-512 builds of the same body compute the same values. Rows are
//! split over rayon threads in whole rows, so the split cannot change bits.

use rayon::prelude::*;

/// How the accumulators start.
#[derive(Clone, Copy)]
pub enum Init<'a> {
    /// All zero.
    Zero,
    /// `init[j]` for every row (a bias).
    Row(&'a [f32]),
}

/// Strided view of the left matrix: element (i, k) is `data[i*rs + k*cs]`,
/// so a transposed operand needs no copy.
#[derive(Clone, Copy)]
pub struct Lhs<'a> {
    /// The values; element (i, k) is `data[i*rs + k*cs]`.
    pub data: &'a [f32],
    /// Row stride: distance in `data` between (i, k) and (i + 1, k).
    pub rs: usize,
    /// Column stride: distance in `data` between (i, k) and (i, k + 1).
    pub cs: usize,
}

/// Rows per task when splitting over threads; any value gives the same bits.
const PAR_ROWS: usize = 64;
/// Below this many multiply-adds the work stays on the calling thread.
const PAR_MIN_WORK: usize = 1 << 18;

/// `out (m x n, row-major) = init + lhs (m x kk) * b (kk x n, row-major)`.
/// Rows are split over the current rayon pool when the product is large.
pub fn matmul(m: usize, kk: usize, n: usize, lhs: Lhs, b: &[f32], init: Init, out: &mut [f32]) {
    assert_eq!(out.len(), m * n, "matmul: out has the wrong length");
    assert!(b.len() >= kk * n, "matmul: b is too short");
    if m == 0 || n == 0 {
        return;
    }
    if let Init::Row(r) = init {
        assert_eq!(r.len(), n, "matmul: init row has the wrong length");
    }
    assert!(lhs.data.len() > (m - 1) * lhs.rs + kk.saturating_sub(1) * lhs.cs || kk == 0);
    if m * n * kk >= PAR_MIN_WORK && m > PAR_ROWS && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(PAR_ROWS * n).enumerate().for_each(|(c, o)| {
            let i0 = c * PAR_ROWS;
            let rows = o.len() / n;
            let sub = Lhs { data: &lhs.data[i0 * lhs.rs..], rs: lhs.rs, cs: lhs.cs };
            dispatch(Product { m: rows, kk, n, lhs: sub, b, init }, o);
        });
    } else {
        dispatch(Product { m, kk, n, lhs, b, init }, out);
    }
}

/// The same product on the calling thread only (for benchmarks and callers
/// that already run inside a parallel loop).
pub(crate) fn matmul_serial(m: usize, kk: usize, n: usize, lhs: Lhs, b: &[f32], init: Init, out: &mut [f32]) {
    assert_eq!(out.len(), m * n);
    assert!(b.len() >= kk * n);
    if m == 0 || n == 0 {
        return;
    }
    dispatch(Product { m, kk, n, lhs, b, init }, out);
}

/// Which instruction set the kernel body is compiled for; chosen once at run
/// time. FMA is deliberately never enabled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// The portable body (16-column tiles; SSE2 on x86_64).
    Baseline,
    /// AVX2 (32-column tiles).
    Avx2,
    /// AVX-512F (64-column tiles).
    Avx512,
}

/// The widest kernel this CPU runs.
pub(crate) fn detected_isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

fn dispatch(p: Product, out: &mut [f32]) {
    static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    let isa = *ISA.get_or_init(detected_isa);
    run_isa(isa, p, out)
}

/// One product's operands: `init + lhs (m x kk) * b (kk x n, row-major)`,
/// the BLAS-style shape beside what it multiplies.
#[derive(Clone, Copy)]
pub struct Product<'a> {
    /// Rows of the left matrix and of the output.
    pub m: usize,
    /// The inner dimension.
    pub kk: usize,
    /// Columns of `b` and of the output.
    pub n: usize,
    /// The left matrix.
    pub lhs: Lhs<'a>,
    /// The right matrix, row-major with row stride `n`.
    pub b: &'a [f32],
    /// How the accumulators start.
    pub init: Init<'a>,
}

/// Runs the kernel compiled for `isa` (which must be supported by this CPU;
/// tests use this to compare the variants bit for bit).
///
/// Each body takes the operands as separate slices, not as the [`Product`]:
/// LLVM marks a reference argument `noalias`, and one inside a struct gets
/// no such mark, so `b` and `lhs` might alias `out` and the accumulators
/// would go through memory (the 32-column tile measured 6 times slower).
pub fn run_isa(isa: Isa, p: Product, out: &mut [f32]) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => {
            assert!(std::is_x86_feature_detected!("avx512f"));
            // SAFETY: the feature was detected above.
            unsafe { body_avx512(p.m, p.kk, p.n, p.lhs, p.b, p.init, out) }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => {
            assert!(std::is_x86_feature_detected!("avx2"));
            // SAFETY: the feature was detected above.
            unsafe { body_avx2(p.m, p.kk, p.n, p.lhs, p.b, p.init, out) }
        }
        _ => body_baseline(p.m, p.kk, p.n, p.lhs, p.b, p.init, out),
    }
}

fn body_baseline(m: usize, kk: usize, n: usize, lhs: Lhs, b: &[f32], init: Init, out: &mut [f32]) {
    body::<16>(Product { m, kk, n, lhs, b, init }, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn body_avx512(m: usize, kk: usize, n: usize, lhs: Lhs, b: &[f32], init: Init, out: &mut [f32]) {
    body::<64>(Product { m, kk, n, lhs, b, init }, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn body_avx2(m: usize, kk: usize, n: usize, lhs: Lhs, b: &[f32], init: Init, out: &mut [f32]) {
    body::<32>(Product { m, kk, n, lhs, b, init }, out)
}

/// Column tiles of width W, W/2, ... down to 8; the last < 8 columns are
/// computed as a zero-padded tile of width 8 (the padding columns are thrown
/// away; columns are independent, so the real ones are unchanged). Rows four at a time (then one at a time); k in
/// blocks of `KC` so that the block of `b` stays in cache, the accumulators
/// going through `out` between blocks (a stored f32 reloads exactly, so the
/// order and the bits are those of one unbroken k loop).
#[inline(always)]
fn body<const W: usize>(p: Product, out: &mut [f32]) {
    let n = p.n;
    let mut j0 = 0;
    while j0 < n {
        let w = n - j0;
        let full = Tile { b: p.b, bs: n, bj: j0, j0, w: 0 };
        if w >= W {
            cols::<W>(p, Tile { w: W, ..full }, out);
            j0 += W;
        } else if W >= 64 && w >= 32 {
            cols::<32>(p, Tile { w: 32, ..full }, out);
            j0 += 32;
        } else if W >= 32 && w >= 16 {
            cols::<16>(p, Tile { w: 16, ..full }, out);
            j0 += 16;
        } else if w >= 8 {
            cols::<8>(p, Tile { w: 8, ..full }, out);
            j0 += 8;
        } else {
            // w < 8: one zero-padded tile finishes the row.
            padded::<8>(p, j0, w, out);
            j0 = n;
        }
    }
}

/// k block length (floats of one b column tile row times KC stay in L1/L2).
const KC: usize = 256;

/// Where a column tile reads `b` and writes `out`.
#[derive(Clone, Copy)]
struct Tile<'a> {
    /// The right matrix (or a padded copy of some of its columns).
    b: &'a [f32],
    /// Row stride of `b`.
    bs: usize,
    /// First column of the tile in `b`.
    bj: usize,
    /// First column of the tile in `out`.
    j0: usize,
    /// Columns actually written (<= the tile width).
    w: usize,
}

/// The last `w` columns from `j0`, through a zero-padded copy of width C.
#[inline(always)]
fn padded<const C: usize>(p: Product, j0: usize, w: usize, out: &mut [f32]) {
    let (kk, n, b) = (p.kk, p.n, p.b);
    let mut pb = vec![0.0f32; kk * C];
    for k in 0..kk {
        pb[k * C..k * C + w].copy_from_slice(&b[k * n + j0..k * n + j0 + w]);
    }
    let mut pinit = [0.0f32; C];
    let init = match p.init {
        Init::Zero => Init::Zero,
        Init::Row(r) => {
            pinit[..w].copy_from_slice(&r[j0..j0 + w]);
            Init::Row(&pinit)
        }
    };
    // Init::Row is indexed from the tile's first column, so shift it here.
    cols_at::<C>(Product { init, ..p }, Tile { b: &pb, bs: C, bj: 0, j0, w }, 0, out);
}

#[inline(always)]
fn cols<const C: usize>(p: Product, t: Tile, out: &mut [f32]) {
    cols_at::<C>(p, t, t.j0, out)
}

/// One column tile for all rows; `ij` is where the tile starts in `p.init`.
/// The tile's `b` is read, never `p.b` (a padded tile reads its copy).
#[inline(always)]
fn cols_at<const C: usize>(p: Product, t: Tile, ij: usize, out: &mut [f32]) {
    let Product { m, kk, n, lhs, init, .. } = p;
    let a = lhs.data;
    let first: [f32; C] = match init {
        Init::Zero => [0.0; C],
        Init::Row(r) => {
            let mut v = [0.0f32; C];
            v[..t.w].copy_from_slice(&r[ij..ij + t.w]);
            v
        }
    };
    #[inline(always)]
    fn load<const C: usize>(out: &[f32], first: &[f32; C], row: usize, k0: usize, n: usize, t: &Tile) -> [f32; C] {
        if k0 == 0 {
            *first
        } else {
            let mut v = [0.0f32; C];
            v[..t.w].copy_from_slice(&out[row * n + t.j0..row * n + t.j0 + t.w]);
            v
        }
    }
    let mut k0 = 0;
    loop {
        let k1 = (k0 + KC).min(kk);
        let mut i = 0;
        while i + 4 <= m {
            let mut acc = [
                load(out, &first, i, k0, n, &t),
                load(out, &first, i + 1, k0, n, &t),
                load(out, &first, i + 2, k0, n, &t),
                load(out, &first, i + 3, k0, n, &t),
            ];
            let base = [i * lhs.rs, (i + 1) * lhs.rs, (i + 2) * lhs.rs, (i + 3) * lhs.rs];
            for k in k0..k1 {
                let o = k * t.bs + t.bj;
                let brow: &[f32; C] = t.b[o..o + C].try_into().unwrap();
                let ak = k * lhs.cs;
                for r in 0..4 {
                    let av = a[base[r] + ak];
                    for c in 0..C {
                        acc[r][c] = acc[r][c] + av * brow[c];
                    }
                }
            }
            for r in 0..4 {
                // Copy out of `acc` first: slicing `acc` itself with the run-time
                // width would keep LLVM from holding it in registers.
                let done: [f32; C] = acc[r];
                out[(i + r) * n + t.j0..(i + r) * n + t.j0 + t.w].copy_from_slice(&done[..t.w]);
            }
            i += 4;
        }
        while i < m {
            let mut acc = load(out, &first, i, k0, n, &t);
            let base = i * lhs.rs;
            for k in k0..k1 {
                let o = k * t.bs + t.bj;
                let brow: &[f32; C] = t.b[o..o + C].try_into().unwrap();
                let av = a[base + k * lhs.cs];
                for c in 0..C {
                    acc[c] = acc[c] + av * brow[c];
                }
            }
            let done: [f32; C] = acc;
            out[i * n + t.j0..i * n + t.j0 + t.w].copy_from_slice(&done[..t.w]);
            i += 1;
        }
        if k1 >= kk {
            break;
        }
        k0 = k1;
    }
}

/// Column sums in row order: `out[j] += sum_i x[i, j]` for i = 0, 1, ...
/// (the bias gradient). Sequential: the order is the definition.
pub(crate) fn col_sums_into(m: usize, n: usize, x: &[f32], out: &mut [f32]) {
    assert_eq!(x.len(), m * n);
    assert_eq!(out.len(), n);
    let mut acc = vec![0.0f32; n];
    for i in 0..m {
        let row = &x[i * n..(i + 1) * n];
        for j in 0..n {
            acc[j] = acc[j] + row[j];
        }
    }
    for j in 0..n {
        out[j] = out[j] + acc[j];
    }
}
