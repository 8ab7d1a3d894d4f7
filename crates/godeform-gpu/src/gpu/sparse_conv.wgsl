// Submanifold sparse convolution over active voxels: out[n, o] = bias[o] +
// sum_k sum_i x[nb[n, k], i] * w[k, i, o], skipping absent neighbours (nb < 0); nb is
// the [N, K] neighbour table of a hashed voxel grid (K = 27 for a 3 x 3 x 3 kernel),
// stored as f32. One invocation per output value.

struct Params {
    n: u32,
    k: u32,
    cin: u32,
    cout: u32,
    has_bias: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> nb: array<f32>;
@group(0) @binding(3) var<storage, read> w: array<f32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    if i >= p.n * p.cout {
        return;
    }
    let n = i / p.cout;
    let o = i % p.cout;
    var acc = select(0.0, bias[o], p.has_bias != 0u);
    for (var k = 0u; k < p.k; k++) {
        let j = nb[n * p.k + k];
        if j < 0.0 {
            continue;
        }
        let src = u32(j) * p.cin;
        let wk = k * p.cin * p.cout + o;
        for (var c = 0u; c < p.cin; c++) {
            acc = fma(x[src + c], w[wk + c * p.cout], acc);
        }
    }
    out[i] = acc;
}
