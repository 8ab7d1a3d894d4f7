// Farthest point sampling, one workgroup per cloud of [B, N, 3]: starting at `start`,
// `count` times pick the point farthest from those picked (ties to the lowest index),
// keeping each point's squared distance to the picked set in `dist` (a [B, N] scratch
// buffer) and reducing the maximum in workgroup memory. Picked indices go to
// out [B, count] as f32.

struct Params {
    batch: u32,
    n: u32,
    count: u32,
    start: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> points: array<f32>;
@group(0) @binding(2) var<storage, read_write> dist: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

const WG: u32 = 256u;
var<workgroup> red_d: array<f32, 256>;
var<workgroup> red_i: array<u32, 256>;
var<workgroup> current: u32;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = wg.x;
    let base = b * p.n;
    for (var j = lid; j < p.n; j += WG) {
        dist[base + j] = 3.4028235e38;
    }
    if lid == 0u {
        current = p.start;
    }
    storageBarrier();
    workgroupBarrier();
    for (var t = 0u; t < p.count; t++) {
        let c = workgroupUniformLoad(&current);
        if lid == 0u {
            out[b * p.count + t] = f32(c);
        }
        let co = (base + c) * 3u;
        let cx = points[co];
        let cy = points[co + 1u];
        let cz = points[co + 2u];
        var best = -1.0;
        var best_j = 0u;
        for (var j = lid; j < p.n; j += WG) {
            let o = (base + j) * 3u;
            let dx = points[o] - cx;
            let dy = points[o + 1u] - cy;
            let dz = points[o + 2u] - cz;
            // A picked point keeps distance -1 so that it is never picked again.
            var d = min(dist[base + j], dx * dx + dy * dy + dz * dz);
            if j == c {
                d = -1.0;
            }
            dist[base + j] = d;
            if d > best {
                best = d;
                best_j = j;
            }
        }
        red_d[lid] = best;
        red_i[lid] = best_j;
        workgroupBarrier();
        for (var stride = WG / 2u; stride > 0u; stride /= 2u) {
            if lid < stride {
                let od = red_d[lid + stride];
                let oi = red_i[lid + stride];
                if od > red_d[lid] || (od == red_d[lid] && oi < red_i[lid]) {
                    red_d[lid] = od;
                    red_i[lid] = oi;
                }
            }
            workgroupBarrier();
        }
        if lid == 0u {
            current = red_i[0];
        }
        workgroupBarrier();
    }
}
