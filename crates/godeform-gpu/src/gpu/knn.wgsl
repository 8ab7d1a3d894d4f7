// Brute-force k nearest neighbours: for every query of [B, Q, 3], the k nearest of the
// points [B, N, 3] by squared distance (ties to the lower index), one invocation per
// query keeping a sorted list. Outputs: sq_dists [B, Q, k] (f32) and indices [B, Q, k]
// stored as f32 (exact below 2^24).

struct Params {
    batch: u32,
    q: u32,
    n: u32,
    k: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> points: array<f32>;
@group(0) @binding(2) var<storage, read> queries: array<f32>;
@group(0) @binding(3) var<storage, read_write> out_idx: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

const MAX_K: u32 = 32u;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let qi = linear_id(wg, groups, lid, 64u);
    if qi >= p.batch * p.q {
        return;
    }
    let b = qi / p.q;
    let qx = queries[qi * 3u];
    let qy = queries[qi * 3u + 1u];
    let qz = queries[qi * 3u + 2u];
    var best_d: array<f32, 32>;
    var best_i: array<u32, 32>;
    var count = 0u;
    for (var j = 0u; j < p.n; j++) {
        let o = (b * p.n + j) * 3u;
        let dx = points[o] - qx;
        let dy = points[o + 1u] - qy;
        let dz = points[o + 2u] - qz;
        let d = dx * dx + dy * dy + dz * dz;
        // Points arrive in increasing index, so a strict comparison keeps ties in index order.
        if count == p.k && d >= best_d[p.k - 1u] {
            continue;
        }
        var slot = min(count, p.k - 1u);
        while slot > 0u && best_d[slot - 1u] > d {
            best_d[slot] = best_d[slot - 1u];
            best_i[slot] = best_i[slot - 1u];
            slot -= 1u;
        }
        best_d[slot] = d;
        best_i[slot] = j;
        count = min(count + 1u, p.k);
    }
    for (var s = 0u; s < p.k; s++) {
        out[qi * p.k + s] = best_d[s];
        out_idx[qi * p.k + s] = f32(best_i[s]);
    }
}
