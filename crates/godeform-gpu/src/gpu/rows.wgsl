// Row-wise kernels: layer norm (op 0), softmax (op 1) and L2 normalisation
// x / max(|x|, eps) (op 2) over the last dimension. Each row takes `lanes` invocations
// (a power of two, at most 256: the host picks the row width rounded up), so a
// workgroup of 256 holds 256 / lanes rows and narrow rows do not leave most of it idle.
// This file holds the ops (`rows_main`); the reduction over a row's lanes and the entry
// point come from one of two endings: rows_plain.wgsl (a tree in workgroup memory) or
// rows_subgroup.wgsl (subgroup shuffles, where the adapter has them). Invocation `slot`
// (0 to 255) of a workgroup works on lane `slot % lanes` of its row; a row's lanes are
// consecutive slots.

struct Params {
    rows: u32,
    cols: u32,
    op: u32,
    eps: f32,
    lanes: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

const WG: u32 = 256u;
var<workgroup> scratch: array<f32, 256>;

// Sum (max when want_max) of `value` over the lanes of one row by a tree in workgroup
// memory, returned to all of them.
fn tree_reduce(value: f32, slot: u32, lane: u32, want_max: bool) -> f32 {
    scratch[slot] = value;
    workgroupBarrier();
    for (var stride = p.lanes / 2u; stride > 0u; stride /= 2u) {
        if lane < stride {
            let other = scratch[slot + stride];
            scratch[slot] = select(scratch[slot] + other, max(scratch[slot], other), want_max);
        }
        workgroupBarrier();
    }
    let total = scratch[slot - lane];
    workgroupBarrier();
    return total;
}

// The work of invocation `slot` of workgroup `group` (the flat workgroup index).
fn rows_main(slot: u32, group: u32) {
    // Every invocation of a workgroup takes the same branch: the op is uniform.
    let lanes = p.lanes;
    let lane = slot % lanes;
    let row = group * (WG / lanes) + slot / lanes;
    let valid = row < p.rows;
    let base = row * p.cols;
    if p.op == 0u {
        var sum = 0.0;
        for (var j = lane; valid && j < p.cols; j += lanes) {
            sum += x[base + j];
        }
        let mean = reduce(sum, slot, lane, false) / f32(p.cols);
        var sq = 0.0;
        for (var j = lane; valid && j < p.cols; j += lanes) {
            let d = x[base + j] - mean;
            sq += d * d;
        }
        let inv = inverseSqrt(reduce(sq, slot, lane, false) / f32(p.cols) + p.eps);
        for (var j = lane; valid && j < p.cols; j += lanes) {
            out[base + j] = (x[base + j] - mean) * inv * gamma[j] + beta[j];
        }
    } else if p.op == 2u {
        var sq = 0.0;
        for (var j = lane; valid && j < p.cols; j += lanes) {
            sq += x[base + j] * x[base + j];
        }
        let inv = 1.0 / max(sqrt(reduce(sq, slot, lane, false)), p.eps);
        for (var j = lane; valid && j < p.cols; j += lanes) {
            out[base + j] = x[base + j] * inv;
        }
    } else {
        var m = -3.4028235e38;
        for (var j = lane; valid && j < p.cols; j += lanes) {
            m = max(m, x[base + j]);
        }
        let row_max = reduce(m, slot, lane, true);
        var sum = 0.0;
        for (var j = lane; valid && j < p.cols; j += lanes) {
            sum += exp(x[base + j] - row_max);
        }
        let inv = 1.0 / reduce(sum, slot, lane, false);
        for (var j = lane; valid && j < p.cols; j += lanes) {
            out[base + j] = exp(x[base + j] - row_max) * inv;
        }
    }
}
