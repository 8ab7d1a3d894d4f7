//! Nearest-neighbour queries: brute force (always available) and a kd-tree (feature
//! `kdtree`). Both return exactly the same neighbours: ordered by squared Euclidean
//! distance, ties broken by the lower point index, with distances computed by the same
//! formula ([`sq_dist`]) so they agree bit for bit.

use glam::Vec3;

use crate::error::{Error, Result};

/// Squared Euclidean distance, `dx*dx + dy*dy + dz*dz` evaluated in this order in f32.
/// Every distance in the crate goes through this formula, so results agree bitwise.
#[inline(always)]
pub fn sq_dist(a: Vec3, b: Vec3) -> f32 {
    let d = a - b;
    d.x * d.x + d.y * d.y + d.z * d.z
}

/// One neighbour: the index of a point in the searched cloud and its squared distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbor {
    /// Index into the searched cloud.
    pub index: u32,
    /// Squared Euclidean distance to the query.
    pub sq_dist: f32,
}

impl Neighbor {
    /// Whether `self` comes before `other`: nearer, or as near with a lower index.
    #[inline(always)]
    fn before(&self, other: &Neighbor) -> bool {
        // Bitwise, not short-circuit: no branch to mispredict on the tie test.
        (self.sq_dist < other.sq_dist)
            | ((self.sq_dist == other.sq_dist) & (self.index < other.index))
    }
}

/// k nearest neighbours for each of a set of queries, stored row-major `queries x k`.
#[derive(Clone, Debug, PartialEq)]
pub struct KnnResult {
    /// Neighbours per query.
    pub k: usize,
    /// Neighbour indices, `queries x k`, nearest first.
    pub indices: Vec<u32>,
    /// Squared distances, `queries x k`, ascending.
    pub sq_dists: Vec<f32>,
}

/// The best `k` neighbours seen so far, kept sorted nearest first in a row of `k`
/// slots (the caller's output row, so nothing is allocated or copied per query): a
/// candidate is tested against the last kept one alone.
struct Best<'a> {
    len: usize,
    items: &'a mut [Neighbor],
    /// A squared distance within which at least `k` points are known to lie: the bound
    /// while the row is not full (infinite when nothing is known).
    limit: f32,
}

impl<'a> Best<'a> {
    /// An empty row whose capacity `k` is the length of `items`.
    fn new(items: &'a mut [Neighbor]) -> Best<'a> {
        Best::within(items, f32::INFINITY)
    }

    /// An empty row that only takes points within `limit` (squared), which must hold at
    /// least `k` points for the row to fill.
    fn within(items: &'a mut [Neighbor], limit: f32) -> Best<'a> {
        Best {
            len: 0,
            items,
            limit,
        }
    }

    /// The distance a candidate must not exceed to enter.
    #[cfg(feature = "kdtree")]
    #[inline(always)]
    fn bound(&self) -> f32 {
        if self.len < self.items.len() {
            self.limit
        } else {
            self.items[self.len - 1].sq_dist
        }
    }

    /// Keeps `n` if it is among the best `k` so far.
    #[inline(always)]
    fn offer(&mut self, n: Neighbor) {
        let k = self.items.len();
        if self.len == k {
            if !n.before(&self.items[k - 1]) {
                return;
            }
        } else if n.sq_dist <= self.limit {
            self.len += 1;
        } else {
            return;
        }
        // Insertion from the end: the farther ones move down a slot (a loop, not a
        // `copy_within`, whose memmove call cost more than these few moves).
        let mut j = self.len - 1;
        while j > 0 && n.before(&self.items[j - 1]) {
            self.items[j] = self.items[j - 1];
            j -= 1;
        }
        self.items[j] = n;
    }
}

fn check_k(k: usize, len: usize) -> Result<()> {
    if k == 0 || k > len {
        return Err(Error::invalid(
            "k",
            format!("must be between 1 and the cloud size {len}, got {k}"),
        ));
    }
    Ok(())
}

/// Bytes a batch query may hold for its results (16 per neighbour: the search's rows,
/// then the indices and squared distances).
pub const MAX_RESULT_BYTES: u64 = 4 << 30;

/// Refuses a batch of `queries x k` neighbours whose results exceed [`MAX_RESULT_BYTES`],
/// before anything is allocated.
fn check_rows(queries: usize, k: usize) -> Result<()> {
    let bytes = (queries as u64).saturating_mul(k as u64).saturating_mul(16);
    if bytes > MAX_RESULT_BYTES {
        return Err(Error::invalid(
            "k",
            format!(
                "{k} neighbours of {queries} queries need {:.1} GiB, more than the limit of {} GiB: \
                 ask for fewer neighbours, or query in chunks",
                bytes as f64 / f64::from(1u32 << 30),
                MAX_RESULT_BYTES >> 30
            ),
        ));
    }
    Ok(())
}

/// The `k` nearest points of `points` to `query` by brute force, nearest first.
pub fn knn_brute(points: &[Vec3], query: Vec3, k: usize) -> Result<Vec<Neighbor>> {
    check_k(k, points.len())?;
    let mut row = empty_row(k);
    let mut best = Best::new(&mut row);
    for (i, &p) in points.iter().enumerate() {
        best.offer(Neighbor {
            index: i as u32,
            sq_dist: sq_dist(p, query),
        });
    }
    Ok(row)
}

/// All points of `points` within distance `radius` of `query` (`sq_dist <= radius^2`),
/// by brute force, nearest first.
pub fn radius_brute(points: &[Vec3], query: Vec3, radius: f32) -> Vec<Neighbor> {
    let r2 = radius * radius;
    let mut out: Vec<Neighbor> = points
        .iter()
        .enumerate()
        .map(|(i, &p)| Neighbor {
            index: i as u32,
            sq_dist: sq_dist(p, query),
        })
        .filter(|n| n.sq_dist <= r2)
        .collect();
    sort_neighbors(&mut out);
    out
}

/// The `k` nearest points of `points` to every query, `queries x k` row-major, through
/// the kd-tree when it is compiled and by brute force otherwise (same result).
pub fn knn(points: &[Vec3], queries: &[Vec3], k: usize) -> Result<KnnResult> {
    crate::error::check_cloud("points", points)?;
    #[cfg(feature = "kdtree")]
    {
        let tree = KdTree::build(points)?;
        if std::ptr::eq(points, queries) {
            // Querying a cloud against itself: the tree's own order is spatially coherent.
            tree.knn_in_order(
                queries,
                k,
                &kdtree::QueryOrder::Sorted(tree.order().to_vec()),
            )
        } else {
            tree.knn_batch(queries, k)
        }
    }
    #[cfg(not(feature = "kdtree"))]
    {
        check_k(k, points.len())?;
        check_rows(queries.len(), k)?;
        crate::error::check_finite("queries", queries)?;
        let found = search_rows(queries.len(), k, |i, best| {
            for (j, &p) in points.iter().enumerate() {
                best.offer(Neighbor {
                    index: j as u32,
                    sq_dist: sq_dist(p, queries[i]),
                });
            }
        })?;
        let (indices, sq_dists) = split_rows(found.chunks(k), found.len());
        Ok(KnnResult {
            k,
            indices,
            sq_dists,
        })
    }
}

/// Runs `search(i, best)` for each of `count` queries, in parallel, and returns the
/// `k` best of each, nearest first, as `count x k` rows.
#[cfg(not(feature = "kdtree"))]
fn search_rows<F>(count: usize, k: usize, search: F) -> Result<Vec<Neighbor>>
where
    F: Fn(usize, &mut Best<'_>) + Sync + Send,
{
    let mut found = empty_row(count * k);
    crate::parallel::fill_rows(&mut found, k, |i, row| search(i, &mut Best::new(row)))?;
    Ok(found)
}

/// `len` placeholder neighbours, to be overwritten (a search with `k <= points` fills
/// every slot).
fn empty_row(len: usize) -> Vec<Neighbor> {
    vec![
        Neighbor {
            index: 0,
            sq_dist: 0.0
        };
        len
    ]
}

/// The indices and distances of `rows`, concatenated in the order given.
fn split_rows<'a>(rows: impl Iterator<Item = &'a [Neighbor]>, len: usize) -> (Vec<u32>, Vec<f32>) {
    let (mut indices, mut sq_dists) = (Vec::with_capacity(len), Vec::with_capacity(len));
    for n in rows.flatten() {
        indices.push(n.index);
        sq_dists.push(n.sq_dist);
    }
    (indices, sq_dists)
}

fn sort_neighbors(out: &mut [Neighbor]) {
    out.sort_unstable_by(|a, b| a.sq_dist.total_cmp(&b.sq_dist).then(a.index.cmp(&b.index)));
}

#[cfg(feature = "kdtree")]
pub use kdtree::KdTree;

#[cfg(feature = "kdtree")]
pub(crate) mod kdtree {
    use super::*;
    use crate::parallel::fill_rows;

    /// Points per leaf: small enough to prune well, large enough to scan with vectors
    /// (at most 32: a leaf's hits are a `u32` bit mask).
    const LEAF_SIZE: usize = 32;
    const _: () = assert!(LEAF_SIZE <= 32);
    /// Batches at least this large are queried in Morton order, so that consecutive
    /// queries walk the same part of the tree (the results keep the caller's order).
    const REORDER_MIN_QUERIES: usize = 2048;
    const LEAF: u32 = u32::MAX;

    /// A node: an inner node splits on `dim` at `split` with children `a` (below) and
    /// `b` (above); a leaf (`dim == LEAF`) holds tree-order points `a..b`.
    #[derive(Clone, Copy, Debug)]
    struct Node {
        split: f32,
        dim: u32,
        a: u32,
        b: u32,
    }

    /// A kd-tree over a point cloud for exact k-NN and radius queries. Splits at the
    /// median of the widest dimension; queries prune by the exact distance to each cell.
    #[derive(Clone, Debug)]
    pub struct KdTree {
        /// Point coordinates in tree order, as structure of arrays.
        xs: Vec<f32>,
        ys: Vec<f32>,
        zs: Vec<f32>,
        /// Original index of each tree-order point.
        indices: Vec<u32>,
        nodes: Vec<Node>,
    }

    impl KdTree {
        /// Builds the tree; the cloud must be non-empty and finite. O(N log N).
        pub fn build(points: &[Vec3]) -> Result<KdTree> {
            crate::error::check_cloud("points", points)?;
            if points.len() >= u32::MAX as usize {
                return Err(Error::invalid("points", "more than 2^32 - 1 points"));
            }
            let mut items: Vec<Item> = points.iter().copied().zip(0..).collect();
            let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
            build_node(&mut items, 0, &mut nodes)?;
            let coord = |axis: usize| items.iter().map(|(p, _)| p[axis]).collect();
            Ok(KdTree {
                xs: coord(0),
                ys: coord(1),
                zs: coord(2),
                indices: items.iter().map(|&(_, i)| i).collect(),
                nodes,
            })
        }

        /// Number of points in the tree.
        pub fn len(&self) -> usize {
            self.indices.len()
        }

        /// Always false: a tree holds at least one point.
        pub fn is_empty(&self) -> bool {
            self.indices.is_empty()
        }

        /// The nearest point to `query` (the lowest index among equally near ones).
        pub fn nearest(&self, query: Vec3) -> Neighbor {
            let mut best = Neighbor {
                index: u32::MAX,
                sq_dist: f32::INFINITY,
            };
            self.visit(query, &mut best);
            best
        }

        /// The `k` nearest points to `query`, nearest first.
        pub fn knn(&self, query: Vec3, k: usize) -> Result<Vec<Neighbor>> {
            check_k(k, self.len())?;
            let mut row = empty_row(k);
            self.visit(query, &mut Best::new(&mut row));
            Ok(row)
        }

        /// All points with `sq_dist <= radius^2` from `query`, nearest first.
        pub fn within_radius(&self, query: Vec3, radius: f32) -> Vec<Neighbor> {
            let mut within = Within {
                r2: radius * radius,
                found: Vec::new(),
            };
            self.visit(query, &mut within);
            sort_neighbors(&mut within.found);
            within.found
        }

        /// The nearest point to every query, in parallel: `(indices, sq_dists)`.
        pub fn nearest_batch(&self, queries: &[Vec3]) -> Result<(Vec<u32>, Vec<f32>)> {
            self.nearest_in_order(queries, &query_order(queries))
        }

        /// [`KdTree::nearest_batch`], processing the queries in the given order.
        pub(crate) fn nearest_in_order(
            &self,
            queries: &[Vec3],
            order: &QueryOrder,
        ) -> Result<(Vec<u32>, Vec<f32>)> {
            crate::error::check_finite("queries", queries)?;
            let found = search_runs(queries, 1, order, |q, limit, row| {
                let mut best = Neighbor {
                    index: u32::MAX,
                    sq_dist: limit,
                };
                self.visit(q, &mut best);
                row[0] = best;
            })?;
            Ok(order.restore(&found, 1))
        }

        /// The `k` nearest points to every query, in parallel.
        pub fn knn_batch(&self, queries: &[Vec3], k: usize) -> Result<KnnResult> {
            self.knn_in_order(queries, k, &query_order(queries))
        }

        /// The indices of the tree's points in tree order (spatially coherent).
        pub fn order(&self) -> &[u32] {
            &self.indices
        }

        /// [`KdTree::knn_batch`], processing the queries in the given order.
        pub(crate) fn knn_in_order(
            &self,
            queries: &[Vec3],
            k: usize,
            order: &QueryOrder,
        ) -> Result<KnnResult> {
            check_k(k, self.len())?;
            check_rows(queries.len(), k)?;
            crate::error::check_finite("queries", queries)?;
            let found = search_runs(queries, k, order, |q, limit, row| {
                self.visit(q, &mut Best::within(row, limit))
            })?;
            let (indices, sq_dists) = order.restore(&found, k);
            Ok(KnnResult {
                k,
                indices,
                sq_dists,
            })
        }

        /// Points within `radius` of every query, in parallel, as CSR: the neighbours of
        /// query `i` are `neighbors[offsets[i]..offsets[i + 1]]`, nearest first.
        pub fn radius_batch(
            &self,
            queries: &[Vec3],
            radius: f32,
        ) -> Result<(Vec<usize>, Vec<Neighbor>)> {
            crate::error::check_finite("queries", queries)?;
            if !(radius >= 0.0 && radius.is_finite()) {
                return Err(Error::invalid(
                    "radius",
                    format!("must be finite and non-negative, got {radius}"),
                ));
            }
            let lists = crate::parallel::map_indices(queries.len(), |i| {
                self.within_radius(queries[i], radius)
            });
            let mut offsets = Vec::with_capacity(lists.len() + 1);
            offsets.push(0);
            let mut flat = Vec::with_capacity(lists.iter().map(Vec::len).sum());
            for list in lists {
                flat.extend_from_slice(&list);
                offsets.push(flat.len());
            }
            Ok((offsets, flat))
        }

        /// Visits the leaves that may hold a point within `collector.bound()` of `q`,
        /// nearer side first, in a copy compiled for AVX2 where the CPU has it (the
        /// same operations, so the same results, in 8 lanes where baseline x86-64 has
        /// 4).
        #[inline]
        fn visit<C: Collector>(&self, q: Vec3, collector: &mut C) {
            #[cfg(target_arch = "x86_64")]
            if crate::simd::simd() >= crate::simd::Simd::Avx2 {
                // SAFETY: the CPU has AVX2 (checked just above).
                unsafe { self.walk_avx2(0, q, [0.0; 3], collector) };
                return;
            }
            self.walk_portable(0, q, [0.0; 3], collector);
        }

        /// [`KdTree::walk`] compiled for the build's target (baseline x86-64 here).
        fn walk_portable<C: Collector>(&self, node: usize, q: Vec3, off: [f32; 3], c: &mut C) {
            self.walk(node, q, off, c, |tree, node, off, c| {
                tree.walk_portable(node, q, off, c)
            });
        }

        /// [`KdTree::walk`] compiled for AVX2; the caller checks that the CPU has it.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn walk_avx2<C: Collector>(&self, node: usize, q: Vec3, off: [f32; 3], c: &mut C) {
            self.walk(node, q, off, c, |tree, node, off, c| {
                // SAFETY: called from the AVX2 copy, so the CPU has AVX2.
                unsafe { tree.walk_avx2(node, q, off, c) }
            });
        }

        /// The traversal behind [`KdTree::visit`] of the subtree at `node`, which
        /// `recurse` continues into a child. `off` holds the per-axis offsets from `q`
        /// to the node's cell; the cell's squared distance is computed from them with
        /// the formula of [`sq_dist`], so (rounding being monotone) it never exceeds
        /// the computed distance of a point inside, and no tie is lost.
        #[inline(always)]
        fn walk<C: Collector>(
            &self,
            node: usize,
            q: Vec3,
            off: [f32; 3],
            collector: &mut C,
            recurse: impl Fn(&KdTree, usize, [f32; 3], &mut C),
        ) {
            let n = self.nodes[node];
            if n.dim == LEAF {
                self.scan_leaf(n, q, collector);
                return;
            }
            let d = n.dim as usize;
            let diff = q[d] - n.split;
            let (near, far) = if diff < 0.0 { (n.a, n.b) } else { (n.b, n.a) };
            recurse(self, near as usize, off, collector);
            // The far cell's offsets, selected in registers: writing `diff` into a copy
            // of `off` in memory and reading it back stalls on store forwarding.
            let far_off: [f32; 3] =
                std::array::from_fn(|axis| if axis == d { diff } else { off[axis] });
            let far_cell =
                far_off[0] * far_off[0] + far_off[1] * far_off[1] + far_off[2] * far_off[2];
            if far_cell <= collector.bound() {
                recurse(self, far as usize, far_off, collector);
            }
        }

        /// Offers the points of leaf `n` within `collector.bound()` of `q`: the
        /// distances of the whole leaf first (a loop the compiler vectorises), then
        /// only those within the bound.
        #[inline(always)]
        fn scan_leaf<C: Collector>(&self, n: Node, q: Vec3, collector: &mut C) {
            let (a, b) = (n.a as usize, n.b as usize);
            let mut d = [0f32; LEAF_SIZE];
            for (((d, &x), &y), &z) in d
                .iter_mut()
                .zip(&self.xs[a..b])
                .zip(&self.ys[a..b])
                .zip(&self.zs[a..b])
            {
                let (dx, dy, dz) = (x - q.x, y - q.y, z - q.z);
                *d = dx * dx + dy * dy + dz * dz;
            }
            let bound = collector.bound();
            let mut within = 0u32;
            for (t, &dist) in d[..b - a].iter().enumerate() {
                within |= u32::from(dist <= bound) << t;
            }
            while within != 0 {
                let t = within.trailing_zeros() as usize;
                within &= within - 1;
                collector.offer(self.indices[a + t], d[t]);
            }
        }
    }

    /// The order in which a batch of queries is processed: Morton (z-order) on a 2^10
    /// grid over the queries' bounding box for large batches, as given for small ones.
    pub(crate) enum QueryOrder {
        Given,
        Sorted(Vec<u32>),
    }

    impl QueryOrder {
        /// The query processed at step `i`.
        #[inline(always)]
        fn get(&self, i: usize) -> usize {
            match self {
                QueryOrder::Given => i,
                QueryOrder::Sorted(order) => order[i] as usize,
            }
        }

        /// Rows of `row_len` neighbours, computed in processing order, as the indices
        /// and distances in the caller's order (one pass, no intermediate copy).
        fn restore(&self, found: &[Neighbor], row_len: usize) -> (Vec<u32>, Vec<f32>) {
            match self {
                QueryOrder::Given => split_rows(found.chunks(row_len), found.len()),
                QueryOrder::Sorted(order) => {
                    // Scattered writes, read in order: stores do not stall on a cache
                    // miss the way the reads of a gather do.
                    let (mut indices, mut sq_dists) =
                        (vec![0u32; found.len()], vec![0f32; found.len()]);
                    for (row, &q) in found.chunks(row_len).zip(order) {
                        let at = q as usize * row_len;
                        let (ri, rd) = (
                            &mut indices[at..at + row_len],
                            &mut sq_dists[at..at + row_len],
                        );
                        for ((i, d), n) in ri.iter_mut().zip(rd.iter_mut()).zip(row) {
                            *i = n.index;
                            *d = n.sq_dist;
                        }
                    }
                    (indices, sq_dists)
                }
            }
        }
    }

    /// Queries are searched in runs of this many, in processing order, each after the
    /// first with a limit from its predecessor's result ([`warm_limit`]).
    const RUN: usize = 8;

    /// The `k` best of every query, `queries x k` rows in processing order, in parallel
    /// over runs: `search(query, limit, row)` fills `row` (nearest first) with the points
    /// within the squared distance `limit`, of which there are at least `k`.
    fn search_runs<F>(
        queries: &[Vec3],
        k: usize,
        order: &QueryOrder,
        search: F,
    ) -> Result<Vec<Neighbor>>
    where
        F: Fn(Vec3, f32, &mut [Neighbor]) + Sync + Send,
    {
        let mut found = empty_row(queries.len() * k);
        fill_rows(&mut found, k * RUN, |run, rows| {
            let mut previous: Option<(Vec3, f32)> = None;
            for (j, row) in rows.chunks_mut(k).enumerate() {
                let q = queries[order.get(run * RUN + j)];
                let limit = previous.map_or(f32::INFINITY, |(p, kth)| warm_limit(p, kth, q));
                search(q, limit, row);
                previous = Some((q, row[k - 1].sq_dist));
            }
        })?;
        Ok(found)
    }

    /// A squared distance from `q` within which lie all the points within `kth` (squared)
    /// of `p`: `(|p - q| + sqrt(kth))^2` by the triangle inequality, widened by 1e-4 to
    /// cover the rounding of every distance involved (a few f32 ulps). Consecutive
    /// queries are close, so it is nearly the k-th distance itself, and the search offers
    /// few points and prunes from the first leaf on.
    #[inline(always)]
    fn warm_limit(p: Vec3, kth: f32, q: Vec3) -> f32 {
        let r = ((p - q).length() + kth.sqrt()) * (1.0 + 1e-4);
        r * r + f32::MIN_POSITIVE
    }

    fn query_order(queries: &[Vec3]) -> QueryOrder {
        if queries.len() < REORDER_MIN_QUERIES {
            return QueryOrder::Given;
        }
        let (lo, hi) = queries
            .iter()
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &p| {
                (lo.min(p), hi.max(p))
            });
        let scale = 1023.0 / (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
        // Spreads the 10 low bits of x so that two zero bits follow each.
        let spread = |v: f32| {
            let mut x = (v as u32 & 0x3ff) as u64;
            x = (x | (x << 16)) & 0x30000ff;
            x = (x | (x << 8)) & 0x300f00f;
            x = (x | (x << 4)) & 0x30c30c3;
            (x | (x << 2)) & 0x9249249
        };
        let mut keyed: Vec<(u64, u32)> = queries
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                let c = (p - lo) * scale;
                (
                    (spread(c.x) | (spread(c.y) << 1) | (spread(c.z) << 2)) << 32 | i as u64,
                    i as u32,
                )
            })
            .collect();
        #[cfg(feature = "parallel")]
        rayon::slice::ParallelSliceMut::par_sort_unstable_by_key(&mut keyed[..], |k| k.0);
        #[cfg(not(feature = "parallel"))]
        keyed.sort_unstable_by_key(|k| k.0);
        QueryOrder::Sorted(keyed.into_iter().map(|k| k.1).collect())
    }

    /// What a traversal gathers: it is offered every point of the leaves it reaches and
    /// tells how far away a cell may be and still matter.
    trait Collector {
        fn bound(&self) -> f32;
        fn offer(&mut self, index: u32, sq_dist: f32);
    }

    impl Collector for Neighbor {
        #[inline(always)]
        fn bound(&self) -> f32 {
            self.sq_dist
        }
        #[inline(always)]
        fn offer(&mut self, index: u32, sq_dist: f32) {
            let cand = Neighbor { index, sq_dist };
            if cand.before(self) {
                *self = cand;
            }
        }
    }

    impl Collector for Best<'_> {
        #[inline(always)]
        fn bound(&self) -> f32 {
            Best::bound(self)
        }
        /// `Best::offer` tests the bound itself.
        #[inline(always)]
        fn offer(&mut self, index: u32, sq_dist: f32) {
            Best::offer(self, Neighbor { index, sq_dist });
        }
    }

    /// Every point within a squared radius.
    struct Within {
        r2: f32,
        found: Vec<Neighbor>,
    }

    impl Collector for Within {
        #[inline(always)]
        fn bound(&self) -> f32 {
            self.r2
        }
        #[inline(always)]
        fn offer(&mut self, index: u32, sq_dist: f32) {
            if sq_dist <= self.r2 {
                self.found.push(Neighbor { index, sq_dist });
            }
        }
    }

    /// Subtrees at least this large are built on two threads.
    #[cfg(feature = "parallel")]
    const PARALLEL_BUILD_MIN: usize = 1 << 15;

    /// Subtrees at least this large check for a cancellation request ([`crate::cancel`])
    /// before they are built: a few milliseconds of work apart.
    const CANCEL_CHECK_MIN: usize = 1 << 15;

    /// A point and its index in the cloud, moved as one while the tree is built: the
    /// median selections compare contiguous values rather than chase indices.
    type Item = (Vec3, u32);

    /// Builds the subtree over `items` (which starts at tree position `start`) and
    /// returns its node index.
    fn build_node(items: &mut [Item], start: usize, nodes: &mut Vec<Node>) -> Result<u32> {
        let id = nodes.len() as u32;
        let len = items.len();
        if len <= LEAF_SIZE {
            let (a, b) = (start as u32, (start + len) as u32);
            nodes.push(Node {
                split: 0.0,
                dim: LEAF,
                a,
                b,
            });
            return Ok(id);
        }
        if len >= CANCEL_CHECK_MIN {
            crate::cancel::check()?;
        }
        let (split, dim, mid) = split_node(items);
        nodes.push(Node {
            split,
            dim: dim as u32,
            a: 0,
            b: 0,
        });
        let (left, right) = items.split_at_mut(mid);
        #[cfg(feature = "parallel")]
        let (a, b) = if len >= PARALLEL_BUILD_MIN {
            let build = |part: &mut [Item], at: usize| -> Result<Vec<Node>> {
                let mut sub = Vec::with_capacity(2 * part.len() / LEAF_SIZE + 1);
                build_node(part, at, &mut sub)?;
                Ok(sub)
            };
            let (l, r) = rayon::join(|| build(left, start), || build(right, start + mid));
            (append_subtree(nodes, l?), append_subtree(nodes, r?))
        } else {
            (
                build_node(left, start, nodes)?,
                build_node(right, start + mid, nodes)?,
            )
        };
        #[cfg(not(feature = "parallel"))]
        let (a, b) = (
            build_node(left, start, nodes)?,
            build_node(right, start + mid, nodes)?,
        );
        nodes[id as usize].a = a;
        nodes[id as usize].b = b;
        Ok(id)
    }

    /// Appends a subtree built on its own (node indices from 0) and returns the index
    /// of its root.
    #[cfg(feature = "parallel")]
    fn append_subtree(nodes: &mut Vec<Node>, sub: Vec<Node>) -> u32 {
        let base = nodes.len() as u32;
        nodes.extend(sub.into_iter().map(|n| {
            if n.dim == LEAF {
                n
            } else {
                Node {
                    a: n.a + base,
                    b: n.b + base,
                    ..n
                }
            }
        }));
        base
    }

    /// Moves the item whose `key` ranks `mid` to `items[mid]`, those below it before,
    /// those above after.
    fn select_median(items: &mut [Item], mid: usize, key: impl Fn(&Vec3) -> f32) {
        items.select_nth_unstable_by(mid, |a, b| key(&a.0).total_cmp(&key(&b.0)));
    }

    /// Splits `items` at the median of the widest dimension of their points: returns
    /// the split value, the dimension, and the position of the median.
    fn split_node(items: &mut [Item]) -> (f32, usize, usize) {
        let (lo, hi) = items
            .iter()
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &(p, _)| {
                (lo.min(p), hi.max(p))
            });
        let extent = hi - lo;
        let dim = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        let mid = items.len() / 2;
        // One comparator per axis, so that none branches on the axis.
        match dim {
            0 => select_median(items, mid, |p| p.x),
            1 => select_median(items, mid, |p| p.y),
            _ => select_median(items, mid, |p| p.z),
        }
        // Points below the median go left, the rest (median and above) go right, so a
        // query exactly on the plane (diff == 0) descends right first and both sides
        // are still searched when the bound allows.
        (items[mid].0[dim], dim, mid)
    }
}
