// The subgroup ending of rows.wgsl (the adapter's `subgroups` feature): the slot of an
// invocation is its place in subgroup order (subgroup_id * size + invocation id), so a
// row's lanes, consecutive slots, fill aligned runs of one subgroup. A reduction is a
// butterfly of subgroupShuffleXor over min(lanes, subgroup size) lanes, then, for rows
// wider than a subgroup, one pass over the row's runs in workgroup memory: two barriers
// where the tree takes log2(lanes) + 2. That pass reads every run, so the host takes
// this kernel only for rows of at most a few subgroups (`rows::MAX_SUBGROUP_RUNS`).

var<private> subgroup_width: u32;

fn reduce(value: f32, slot: u32, lane: u32, want_max: bool) -> f32 {
    let width = min(p.lanes, subgroup_width);
    var v = value;
    for (var mask = width / 2u; mask > 0u; mask /= 2u) {
        let other = subgroupShuffleXor(v, mask);
        v = select(v + other, max(v, other), want_max);
    }
    // Every lane of a run of `width` now holds the run's result; combine the row's runs.
    scratch[slot] = v;
    workgroupBarrier();
    let first = slot - lane;
    var total = scratch[first];
    for (var k = width; k < p.lanes; k += width) {
        let other = scratch[first + k];
        total = select(total + other, max(total, other), want_max);
    }
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(256, 1, 1)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(subgroup_id) subgroup: u32,
    @builtin(subgroup_size) size: u32,
    @builtin(subgroup_invocation_id) index: u32,
) {
    subgroup_width = size;
    rows_main(subgroup * size + index, wg.y * groups.x + wg.x);
}
