// Copies rows of columns: out[r, offset + c] = x[src(r), c] for c < cols, where src(r)
// is idx[r] when gathering and r otherwise (concatenation writes one part at a time).

struct Params {
    rows: u32,
    cols: u32,
    out_cols: u32,
    offset: u32,
    gather: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    if i >= p.rows * p.cols {
        return;
    }
    let r = i / p.cols;
    let c = i % p.cols;
    let src = select(r, idx[r], p.gather != 0u);
    out[r * p.out_cols + p.offset + c] = x[src * p.cols + c];
}
