// Fused multi-head attention with online softmax (flash-style): out = softmax(q k^T *
// scale, masked) v per head, the score matrix never stored. A workgroup owns 16 query
// rows of one (batch, head) and up to VC * 64 of its value columns, and walks the keys
// 16 at a time: the query and key tiles, the scores and a 64-wide value tile in
// workgroup memory, running max and sum per row, and the owned outputs (4 per invocation
// and 64-wide value chunk) in registers, rescaled as the maximum grows and written once
// at the end. Works for any head sizes: scores are accumulated over 64-wide chunks of
// the query/key dimension (the query tile is loaded once when there is one chunk), each
// key tile's scores serve all of the workgroup's value chunks, and value dimensions
// beyond VC * 64 take further workgroups, which recompute the scores.
// VC (value chunks per workgroup) is set by the host's prefix: 1 for heads of at most
// 64 values (`attention`), 12 for wider ones (`attention_wide`, up to 768 values).
// Grid: (query tiles x value groups, heads, batch). Layouts: q [B, nq, heads * dq],
// k [B, nk, heads * dq], v [B, nk, heads * dv], mask [B, nk] (> 0.5 = attend),
// out [B, nq, heads * dv].

struct Params {
    nq: u32,
    nk: u32,
    heads: u32,
    dq: u32,
    dv: u32,
    has_mask: u32,
    scale: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read> mask: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

const QT: u32 = 16u;
const KT: u32 = 16u;
const DC: u32 = 64u;
const WG: u32 = 256u;
// Outputs per invocation and value chunk: QT * DC / WG.
const OWN: u32 = 4u;
const ACC: u32 = OWN * VC;
// Scores of masked keys; anything below half of it is treated as masked.
const MASKED: f32 = -3.0e38;

var<workgroup> q_tile: array<array<f32, 64>, 16>;
var<workgroup> k_tile: array<array<f32, 64>, 16>;
var<workgroup> v_tile: array<array<f32, 64>, 16>;
var<workgroup> weights: array<array<f32, 16>, 16>;
var<workgroup> row_max: array<f32, 16>;
var<workgroup> row_sum: array<f32, 16>;
var<workgroup> row_rescale: array<f32, 16>;

// Loads the value tile of keys k0.. and columns dv0 .. dv0 + width of (b, h).
fn load_values(b: u32, h: u32, k0: u32, dv0: u32, width: u32, lid: u32) {
    let v_stride = p.heads * p.dv;
    for (var e = lid; e < KT * width; e += WG) {
        let j = e / width;
        let d = e % width;
        let key_j = k0 + j;
        v_tile[j][d] = select(0.0, v[(b * p.nk + key_j) * v_stride + h * p.dv + dv0 + d], key_j < p.nk);
    }
}

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let span = DC * VC;
    let v_groups = (p.dv + span - 1u) / span;
    let q0 = (wg.x / v_groups) * QT;
    let dv_base = (wg.x % v_groups) * span;
    // The workgroup's value chunks: columns dv_base + c * DC .., c < chunks_here.
    let chunks_here = (min(span, p.dv - dv_base) + DC - 1u) / DC;
    let h = wg.y;
    let b = wg.z;
    let qi = lid / KT;
    let kj = lid % KT;
    let q_stride = p.heads * p.dq;
    let v_stride = p.heads * p.dv;

    var acc: array<f32, ACC>;
    if lid < QT {
        row_max[lid] = MASKED;
        row_sum[lid] = 0.0;
    }

    let key_tiles = (p.nk + KT - 1u) / KT;
    let chunks = (p.dq + DC - 1u) / DC;
    for (var t = 0u; t < key_tiles; t++) {
        let k0 = t * KT;
        var s = 0.0;
        for (var c = 0u; c < chunks; c++) {
            let d0 = c * DC;
            let load_q = chunks > 1u || t == 0u;
            for (var e = lid; e < QT * DC; e += WG) {
                let r = e / DC;
                let d = d0 + e % DC;
                if load_q {
                    let row_q = q0 + r;
                    q_tile[r][e % DC] = select(0.0, q[(b * p.nq + row_q) * q_stride + h * p.dq + d], row_q < p.nq && d < p.dq);
                }
                let row_k = k0 + r;
                k_tile[r][e % DC] = select(0.0, k[(b * p.nk + row_k) * q_stride + h * p.dq + d], row_k < p.nk && d < p.dq);
            }
            workgroupBarrier();
            for (var d = 0u; d < DC; d++) {
                s = fma(q_tile[qi][d], k_tile[kj][d], s);
            }
            workgroupBarrier();
        }
        let key = k0 + kj;
        var attend = key < p.nk;
        if attend && p.has_mask != 0u {
            attend = mask[b * p.nk + key] > 0.5;
        }
        weights[qi][kj] = select(MASKED, s * p.scale, attend);
        load_values(b, h, k0, dv_base, min(DC, p.dv - dv_base), lid);
        workgroupBarrier();

        if lid < QT {
            let old_max = row_max[lid];
            var new_max = old_max;
            for (var j = 0u; j < KT; j++) {
                new_max = max(new_max, weights[lid][j]);
            }
            var sum = 0.0;
            for (var j = 0u; j < KT; j++) {
                let w = select(0.0, exp(weights[lid][j] - new_max), weights[lid][j] > 0.5 * MASKED);
                weights[lid][j] = w;
                sum += w;
            }
            let rescale = exp(old_max - new_max);
            row_rescale[lid] = rescale;
            row_sum[lid] = row_sum[lid] * rescale + sum;
            row_max[lid] = new_max;
        }
        workgroupBarrier();

        for (var c = 0u; c < VC; c++) {
            let dv0 = dv_base + c * DC;
            if c > 0u {
                // The previous chunk's reads of the value tile are done; load this one.
                workgroupBarrier();
                if c < chunks_here {
                    load_values(b, h, k0, dv0, min(DC, p.dv - dv0), lid);
                }
                workgroupBarrier();
            }
            if c < chunks_here {
                let width = min(DC, p.dv - dv0);
                for (var o = 0u; o < OWN; o++) {
                    let e = lid + o * WG;
                    if e < QT * width {
                        let r = e / width;
                        let d = e % width;
                        var a = acc[c * OWN + o] * row_rescale[r];
                        for (var j = 0u; j < KT; j++) {
                            a = fma(weights[r][j], v_tile[j][d], a);
                        }
                        acc[c * OWN + o] = a;
                    }
                }
            }
        }
        workgroupBarrier();
    }

    // Constant loop bounds throughout, so that `acc` can stay in registers.
    for (var c = 0u; c < VC; c++) {
        let dv0 = dv_base + c * DC;
        let width = min(DC, p.dv - min(dv0, p.dv));
        for (var o = 0u; o < OWN; o++) {
            let e = lid + o * WG;
            let r = e / max(width, 1u);
            if c < chunks_here && e < QT * width && q0 + r < p.nq {
                let out_i = (b * p.nq + q0 + r) * v_stride + h * p.dv + dv0 + e % width;
                out[out_i] = select(0.0, acc[c * OWN + o] / row_sum[r], row_sum[r] > 0.0);
            }
        }
    }
}
