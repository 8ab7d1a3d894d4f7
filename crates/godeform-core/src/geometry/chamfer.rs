//! Chamfer distance, the paper's definition:
//! `CD(A, B) = mean_a min_b |a - b|^2 + mean_b min_a |b - a|^2` (squared L2, both ways),
//! with the nearest index of every point.
//!
//! Small clouds go through a blocked brute-force kernel (both directions in one pass,
//! vectorised with AVX2 where the CPU has it); large ones through kd-trees. Both give
//! the same nearest neighbours as [`crate::geometry::neighbors::knn_brute`] (ties to the lower
//! index) with bitwise-equal distances ([`crate::geometry::neighbors::sq_dist`]).

use glam::Vec3;

use crate::error::{Error, Result, check_cloud};
use crate::geometry::cloud::Batch;

/// Which terms to compute.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Direction {
    /// Both terms (the paper's definition).
    #[default]
    Both,
    /// Only `mean_a min_b |a - b|^2` (for example a partial observation against a
    /// complete prediction).
    AToB,
}

/// How the nearest neighbours are found. All give identical results.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Method {
    /// Brute force for small clouds, kd-tree (when compiled) for large ones.
    #[default]
    Auto,
    /// The blocked brute-force kernel.
    BruteForce,
    /// kd-trees over both clouds (feature `kdtree`).
    KdTree,
}

/// Options of [`chamfer`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ChamferOptions {
    /// Terms to compute.
    pub direction: Direction,
    /// Algorithm.
    pub method: Method,
}

/// The Chamfer distance and the nearest neighbours behind it.
#[derive(Clone, Debug, PartialEq)]
pub struct Chamfer {
    /// `a_to_b + b_to_a` (or `a_to_b` alone for [`Direction::AToB`]).
    pub distance: f64,
    /// `mean_a min_b |a - b|^2`.
    pub a_to_b: f64,
    /// `mean_b min_a |b - a|^2`; 0 for [`Direction::AToB`].
    pub b_to_a: f64,
    /// For each point of A, the index of its nearest point in B.
    pub nearest_in_b: Vec<u32>,
    /// For each point of A, the squared distance to it.
    pub sq_dist_a: Vec<f32>,
    /// For each point of B, the index of its nearest point in A (empty for `AToB`).
    pub nearest_in_a: Vec<u32>,
    /// For each point of B, the squared distance to it (empty for `AToB`).
    pub sq_dist_b: Vec<f32>,
}

/// Above this many point pairs, [`Method::Auto`] switches from brute force to kd-trees.
pub const BRUTE_FORCE_MAX_PAIRS: usize = 6 << 20;

/// The Chamfer distance between clouds `a` and `b` (both non-empty and finite).
pub fn chamfer(a: &[Vec3], b: &[Vec3], options: ChamferOptions) -> Result<Chamfer> {
    check_cloud("cloud A", a)?;
    check_cloud("cloud B", b)?;
    let both = options.direction == Direction::Both;
    let (nearest_in_b, sq_dist_a, nearest_in_a, sq_dist_b) =
        match resolve(options.method, a.len(), b.len())? {
            Method::KdTree => kdtree_nearest(a, b, both)?,
            _ => brute::nearest_both(a, b, both)?,
        };
    let mean = |d: &[f32]| {
        if d.is_empty() {
            0.0
        } else {
            d.iter().map(|&x| f64::from(x)).sum::<f64>() / d.len() as f64
        }
    };
    let a_to_b = mean(&sq_dist_a);
    let b_to_a = mean(&sq_dist_b);
    Ok(Chamfer {
        distance: a_to_b + b_to_a,
        a_to_b,
        b_to_a,
        nearest_in_b,
        sq_dist_a,
        nearest_in_a,
        sq_dist_b,
    })
}

/// Chamfer distances between matching clouds of two batches (`B x N` and `B x M`),
/// computed in parallel over the batch.
pub fn chamfer_batch(a: Batch<'_>, b: Batch<'_>, options: ChamferOptions) -> Result<Vec<Chamfer>> {
    a.zip_map(&b, |x, y| chamfer(x, y, options))
}

fn resolve(method: Method, n: usize, m: usize) -> Result<Method> {
    match method {
        Method::Auto if cfg!(feature = "kdtree") && n.saturating_mul(m) > BRUTE_FORCE_MAX_PAIRS => {
            Ok(Method::KdTree)
        }
        Method::Auto => Ok(Method::BruteForce),
        Method::KdTree if !cfg!(feature = "kdtree") => Err(Error::invalid(
            "method",
            "the kd-tree was not compiled in (feature `kdtree`)",
        )),
        other => Ok(other),
    }
}

type Nearest = (Vec<u32>, Vec<f32>, Vec<u32>, Vec<f32>);

#[cfg(feature = "kdtree")]
fn kdtree_nearest(a: &[Vec3], b: &[Vec3], both: bool) -> Result<Nearest> {
    use crate::geometry::neighbors::KdTree;
    use crate::geometry::neighbors::kdtree::QueryOrder;
    let tree_b = KdTree::build(b)?;
    if !both {
        let (ia, da) = tree_b.nearest_batch(a)?;
        return Ok((ia, da, Vec::new(), Vec::new()));
    }
    // Each cloud is queried in the order of its own tree, which is spatially coherent.
    let tree_a = KdTree::build(a)?;
    let (ia, da) = tree_b.nearest_in_order(a, &QueryOrder::Sorted(tree_a.order().to_vec()))?;
    let (ib, db) = tree_a.nearest_in_order(b, &QueryOrder::Sorted(tree_b.order().to_vec()))?;
    Ok((ia, da, ib, db))
}

#[cfg(not(feature = "kdtree"))]
fn kdtree_nearest(_: &[Vec3], _: &[Vec3], _: bool) -> Result<Nearest> {
    Err(Error::invalid(
        "method",
        "the kd-tree was not compiled in (feature `kdtree`)",
    ))
}

/// The blocked brute-force nearest-neighbour kernel.
mod brute {
    use super::*;

    /// Lanes per column block in the portable and AVX2 kernels (one AVX register of f32).
    const LANES: usize = 8;
    /// Padding of the clouds' structure-of-arrays copies: a multiple of every kernel's
    /// lane count (16 for AVX-512).
    const PAD: usize = 16;
    /// Rows of A processed together, reusing each loaded block of B (the AVX-512 kernel,
    /// with twice the registers, takes twice as many).
    const ROWS: usize = 4;
    const ROWS_512: usize = 8;
    /// Below this many pairs one thread does the whole job.
    const PARALLEL_MIN_PAIRS: usize = 1 << 17;
    /// Pairs a task compares between two checks for a cancellation request
    /// ([`crate::cancel`]): about 10 ms of work.
    const CANCEL_CHECK_PAIRS: usize = 1 << 25;

    /// Structure-of-arrays copy of a cloud, padded with NaN (never nearer than anything).
    struct Soa {
        x: Vec<f32>,
        y: Vec<f32>,
        z: Vec<f32>,
    }

    impl Soa {
        fn new(points: &[Vec3], multiple: usize) -> Soa {
            let len = points.len().div_ceil(multiple) * multiple;
            let mut soa = Soa {
                x: vec![f32::NAN; len],
                y: vec![f32::NAN; len],
                z: vec![f32::NAN; len],
            };
            for (i, p) in points.iter().enumerate() {
                soa.x[i] = p.x;
                soa.y[i] = p.y;
                soa.z[i] = p.z;
            }
            soa
        }
    }

    /// Per-column running minimum over a range of rows.
    struct Columns {
        best: Vec<f32>,
        index: Vec<u32>,
    }

    /// Nearest point of `b` for every point of `a` and, if `both`, of `a` for every
    /// point of `b`: `(nearest_in_b, sq_dist_a, nearest_in_a, sq_dist_b)`.
    pub(super) fn nearest_both(a: &[Vec3], b: &[Vec3], both: bool) -> Result<Nearest> {
        if a.len() * b.len() >= PARALLEL_MIN_PAIRS {
            crate::parallel::wake();
        }
        let sa = Soa::new(a, ROWS_512);
        let sb = Soa::new(b, PAD);
        let rows = sa.x.len();
        let threads = if a.len() * b.len() < PARALLEL_MIN_PAIRS {
            1
        } else {
            crate::parallel::threads()
        };
        let rows_per_task = rows.div_ceil(threads).div_ceil(ROWS_512) * ROWS_512;
        let mut row_index = vec![0u32; rows];
        let mut row_best = vec![0f32; rows];
        let tasks: Vec<(usize, &mut [u32], &mut [f32])> = row_index
            .chunks_mut(rows_per_task)
            .zip(row_best.chunks_mut(rows_per_task))
            .enumerate()
            .map(|(t, (ri, rb))| (t * rows_per_task, ri, rb))
            .collect();
        let run = |(start, ri, rb): (usize, &mut [u32], &mut [f32])| -> Columns {
            let mut cols = Columns {
                best: vec![f32::INFINITY; sb.x.len()],
                index: vec![0; sb.x.len()],
            };
            // Rows in blocks, in order (the column minima keep the lower row on ties),
            // checking for a stop between blocks.
            let block = (CANCEL_CHECK_PAIRS / sb.x.len().max(1))
                .max(1)
                .div_ceil(ROWS_512)
                * ROWS_512;
            for (at, (ri, rb)) in ri.chunks_mut(block).zip(rb.chunks_mut(block)).enumerate() {
                if crate::cancel::requested() {
                    break;
                }
                let cols = both.then_some(&mut cols);
                kernel_dispatch(&sa, &sb, start + at * block, ri, rb, cols);
            }
            cols
        };
        #[cfg(feature = "parallel")]
        let columns: Vec<Columns> = {
            use rayon::prelude::*;
            tasks.into_par_iter().map(run).collect()
        };
        #[cfg(not(feature = "parallel"))]
        let columns: Vec<Columns> = tasks.into_iter().map(run).collect();

        crate::cancel::check()?;
        row_index.truncate(a.len());
        row_best.truncate(a.len());
        if !both {
            return Ok((row_index, row_best, Vec::new(), Vec::new()));
        }
        // Merge the tasks' column minima in row order, so ties keep the lower row.
        let mut merged = Columns {
            best: vec![f32::INFINITY; b.len()],
            index: vec![0; b.len()],
        };
        for cols in &columns {
            for j in 0..b.len() {
                if cols.best[j] < merged.best[j] {
                    merged.best[j] = cols.best[j];
                    merged.index[j] = cols.index[j];
                }
            }
        }
        Ok((row_index, row_best, merged.index, merged.best))
    }

    fn kernel_dispatch(
        sa: &Soa,
        sb: &Soa,
        start: usize,
        ri: &mut [u32],
        rb: &mut [f32],
        cols: Option<&mut Columns>,
    ) {
        match crate::simd::simd() {
            // SAFETY: `simd()` reports only levels the CPU supports.
            #[cfg(target_arch = "x86_64")]
            crate::simd::Simd::Avx512 => unsafe { kernel_avx512(sa, sb, start, ri, rb, cols) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            crate::simd::Simd::Avx2 => unsafe { kernel_avx2(sa, sb, start, ri, rb, cols) },
            _ => kernel(sa, sb, start, ri, rb, cols),
        }
    }

    /// [`kernel`] with AVX2 intrinsics: the same lanes, comparisons and reduction.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn kernel_avx2(
        sa: &Soa,
        sb: &Soa,
        start: usize,
        ri: &mut [u32],
        rb: &mut [f32],
        mut cols: Option<&mut Columns>,
    ) {
        use std::arch::x86_64::*;
        let len = sb.x.len().min(sb.y.len()).min(sb.z.len()) / LANES * LANES;
        if let Some(c) = cols.as_deref() {
            assert!(
                c.best.len() >= len && c.index.len() >= len,
                "column minima cover every padded column"
            );
        }
        let step = _mm256_set1_epi32(LANES as i32);
        for (block, (ri, rb)) in ri
            .chunks_exact_mut(ROWS)
            .zip(rb.chunks_exact_mut(ROWS))
            .enumerate()
        {
            let r0 = start + block * ROWS;
            let ax: [__m256; ROWS] = std::array::from_fn(|r| _mm256_set1_ps(sa.x[r0 + r]));
            let ay: [__m256; ROWS] = std::array::from_fn(|r| _mm256_set1_ps(sa.y[r0 + r]));
            let az: [__m256; ROWS] = std::array::from_fn(|r| _mm256_set1_ps(sa.z[r0 + r]));
            let row_ids: [__m256i; ROWS] =
                std::array::from_fn(|r| _mm256_set1_epi32((r0 + r) as i32));
            let mut best = [_mm256_set1_ps(f32::INFINITY); ROWS];
            let mut arg = [_mm256_setzero_si256(); ROWS];
            let mut idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            for j0 in (0..len).step_by(LANES) {
                // SAFETY: j0 + LANES <= len, within every array (checked above for the columns).
                unsafe {
                    let bx = _mm256_loadu_ps(sb.x.as_ptr().add(j0));
                    let by = _mm256_loadu_ps(sb.y.as_ptr().add(j0));
                    let bz = _mm256_loadu_ps(sb.z.as_ptr().add(j0));
                    let mut d = [_mm256_setzero_ps(); ROWS];
                    for r in 0..ROWS {
                        let dx = _mm256_sub_ps(ax[r], bx);
                        let dy = _mm256_sub_ps(ay[r], by);
                        let dz = _mm256_sub_ps(az[r], bz);
                        d[r] = _mm256_add_ps(
                            _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                            _mm256_mul_ps(dz, dz),
                        );
                        let better = _mm256_cmp_ps::<_CMP_LT_OQ>(d[r], best[r]);
                        best[r] = _mm256_blendv_ps(best[r], d[r], better);
                        arg[r] = _mm256_blendv_epi8(arg[r], idx, _mm256_castps_si256(better));
                    }
                    if let Some(c) = cols.as_deref_mut() {
                        let mut cb = _mm256_loadu_ps(c.best.as_ptr().add(j0));
                        let mut ci = _mm256_loadu_si256(c.index.as_ptr().add(j0).cast());
                        for r in 0..ROWS {
                            let better = _mm256_cmp_ps::<_CMP_LT_OQ>(d[r], cb);
                            cb = _mm256_blendv_ps(cb, d[r], better);
                            ci = _mm256_blendv_epi8(ci, row_ids[r], _mm256_castps_si256(better));
                        }
                        _mm256_storeu_ps(c.best.as_mut_ptr().add(j0), cb);
                        _mm256_storeu_si256(c.index.as_mut_ptr().add(j0).cast(), ci);
                    }
                }
                idx = _mm256_add_epi32(idx, step);
            }
            for r in 0..ROWS {
                let (mut lanes, mut args) = ([0f32; LANES], [0u32; LANES]);
                // SAFETY: each array holds exactly one register.
                unsafe {
                    _mm256_storeu_ps(lanes.as_mut_ptr(), best[r]);
                    _mm256_storeu_si256(args.as_mut_ptr().cast(), arg[r]);
                }
                (rb[r], ri[r]) = reduce_lanes(&lanes, &args);
            }
        }
    }

    /// [`kernel`] with AVX-512: sixteen lanes, comparisons into mask registers.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn kernel_avx512(
        sa: &Soa,
        sb: &Soa,
        start: usize,
        ri: &mut [u32],
        rb: &mut [f32],
        mut cols: Option<&mut Columns>,
    ) {
        use std::arch::x86_64::*;
        const W: usize = 16;
        let len = sb.x.len().min(sb.y.len()).min(sb.z.len()) / W * W;
        if let Some(c) = cols.as_deref() {
            assert!(
                c.best.len() >= len && c.index.len() >= len,
                "column minima cover every padded column"
            );
        }
        let step = _mm512_set1_epi32(W as i32);
        for (block, (ri, rb)) in ri
            .chunks_exact_mut(ROWS_512)
            .zip(rb.chunks_exact_mut(ROWS_512))
            .enumerate()
        {
            let r0 = start + block * ROWS_512;
            let ax: [__m512; ROWS_512] = std::array::from_fn(|r| _mm512_set1_ps(sa.x[r0 + r]));
            let ay: [__m512; ROWS_512] = std::array::from_fn(|r| _mm512_set1_ps(sa.y[r0 + r]));
            let az: [__m512; ROWS_512] = std::array::from_fn(|r| _mm512_set1_ps(sa.z[r0 + r]));
            let row_ids: [__m512i; ROWS_512] =
                std::array::from_fn(|r| _mm512_set1_epi32((r0 + r) as i32));
            let mut best = [_mm512_set1_ps(f32::INFINITY); ROWS_512];
            let mut arg = [_mm512_setzero_si512(); ROWS_512];
            let mut idx = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
            for j0 in (0..len).step_by(W) {
                // SAFETY: j0 + W <= len, within every array (checked above for the columns).
                unsafe {
                    let bx = _mm512_loadu_ps(sb.x.as_ptr().add(j0));
                    let by = _mm512_loadu_ps(sb.y.as_ptr().add(j0));
                    let bz = _mm512_loadu_ps(sb.z.as_ptr().add(j0));
                    let mut d = [_mm512_setzero_ps(); ROWS_512];
                    for r in 0..ROWS_512 {
                        let dx = _mm512_sub_ps(ax[r], bx);
                        let dy = _mm512_sub_ps(ay[r], by);
                        let dz = _mm512_sub_ps(az[r], bz);
                        d[r] = _mm512_add_ps(
                            _mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
                            _mm512_mul_ps(dz, dz),
                        );
                        let better = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d[r], best[r]);
                        best[r] = _mm512_mask_mov_ps(best[r], better, d[r]);
                        arg[r] = _mm512_mask_mov_epi32(arg[r], better, idx);
                    }
                    if let Some(c) = cols.as_deref_mut() {
                        let mut cb = _mm512_loadu_ps(c.best.as_ptr().add(j0));
                        let mut ci = _mm512_loadu_si512(c.index.as_ptr().add(j0).cast());
                        for r in 0..ROWS_512 {
                            let better = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d[r], cb);
                            cb = _mm512_mask_mov_ps(cb, better, d[r]);
                            ci = _mm512_mask_mov_epi32(ci, better, row_ids[r]);
                        }
                        _mm512_storeu_ps(c.best.as_mut_ptr().add(j0), cb);
                        _mm512_storeu_si512(c.index.as_mut_ptr().add(j0).cast(), ci);
                    }
                }
                idx = _mm512_add_epi32(idx, step);
            }
            for r in 0..ROWS_512 {
                let (mut lanes, mut args) = ([0f32; W], [0u32; W]);
                // SAFETY: each array holds exactly one register.
                unsafe {
                    _mm512_storeu_ps(lanes.as_mut_ptr(), best[r]);
                    _mm512_storeu_si512(args.as_mut_ptr().cast(), arg[r]);
                }
                (rb[r], ri[r]) = reduce_lanes(&lanes, &args);
            }
        }
    }

    /// The lowest lane value, the lowest index among lanes that hold it.
    fn reduce_lanes<const W: usize>(best: &[f32; W], arg: &[u32; W]) -> (f32, u32) {
        let (mut bd, mut bi) = (f32::INFINITY, u32::MAX);
        for l in 0..W {
            if best[l] < bd || (best[l] == bd && arg[l] < bi) {
                bd = best[l];
                bi = arg[l];
            }
        }
        (bd, bi)
    }

    /// Rows `start..start + ri.len()` of A against all of B. Lanes keep the first
    /// (lowest) index of their minimum because the scan goes in increasing order and
    /// uses a strict `<`; the lane reduction then takes the lowest index among ties.
    fn kernel(
        sa: &Soa,
        sb: &Soa,
        start: usize,
        ri: &mut [u32],
        rb: &mut [f32],
        mut cols: Option<&mut Columns>,
    ) {
        for (block, (ri, rb)) in ri
            .chunks_exact_mut(ROWS)
            .zip(rb.chunks_exact_mut(ROWS))
            .enumerate()
        {
            let r0 = start + block * ROWS;
            let ax: [f32; ROWS] = std::array::from_fn(|r| sa.x[r0 + r]);
            let ay: [f32; ROWS] = std::array::from_fn(|r| sa.y[r0 + r]);
            let az: [f32; ROWS] = std::array::from_fn(|r| sa.z[r0 + r]);
            let mut best = [[f32::INFINITY; LANES]; ROWS];
            let mut arg = [[0u32; LANES]; ROWS];
            let (bxs, _) = sb.x.as_chunks::<LANES>();
            let (bys, _) = sb.y.as_chunks::<LANES>();
            let (bzs, _) = sb.z.as_chunks::<LANES>();
            let mut col_blocks = cols.as_deref_mut().map(|c| {
                (
                    c.best.as_chunks_mut::<LANES>().0,
                    c.index.as_chunks_mut::<LANES>().0,
                )
            });
            for (c, ((bx, by), bz)) in bxs.iter().zip(bys).zip(bzs).enumerate() {
                let j0 = c * LANES;
                let mut d = [[0f32; LANES]; ROWS];
                for r in 0..ROWS {
                    for l in 0..LANES {
                        let dx = ax[r] - bx[l];
                        let dy = ay[r] - by[l];
                        let dz = az[r] - bz[l];
                        d[r][l] = dx * dx + dy * dy + dz * dz;
                        let better = d[r][l] < best[r][l];
                        best[r][l] = if better { d[r][l] } else { best[r][l] };
                        arg[r][l] = if better { (j0 + l) as u32 } else { arg[r][l] };
                    }
                }
                if let Some((cbs, cis)) = col_blocks.as_mut() {
                    let (cb, ci) = (&mut cbs[c], &mut cis[c]);
                    for r in 0..ROWS {
                        for l in 0..LANES {
                            let better = d[r][l] < cb[l];
                            cb[l] = if better { d[r][l] } else { cb[l] };
                            ci[l] = if better { (r0 + r) as u32 } else { ci[l] };
                        }
                    }
                }
            }
            for r in 0..ROWS {
                (rb[r], ri[r]) = reduce_lanes(&best[r], &arg[r]);
            }
        }
    }
}
