// Shared by the kernels: activations (codes as in ops::Activation) and the linear index
// of an invocation in a 2-D grid of workgroups (the grid is 2-D so that more than
// 65535 workgroups can be launched).

// erf (Abramowitz and Stegun 7.1.26): error 1.5e-7 in exact arithmetic, below 1e-6 in f32.
fn erf_approx(x: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.3275911 * abs(x));
    let poly = ((((1.061405429 * t - 1.453152027) * t + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t;
    let y = 1.0 - poly * exp(-x * x);
    return select(-y, y, x >= 0.0);
}

fn activate(x: f32, code: u32) -> f32 {
    switch code {
        case 1u: { return max(x, 0.0); }
        case 2u: { return 0.5 * x * (1.0 + erf_approx(x * 0.70710678118654752)); }
        case 3u: { return x / (1.0 + exp(-x)); }
        default: { return x; }
    }
}

fn linear_id(wg: vec3<u32>, groups: vec3<u32>, lid: u32, size: u32) -> u32 {
    return (wg.y * groups.x + wg.x) * size + lid;
}
