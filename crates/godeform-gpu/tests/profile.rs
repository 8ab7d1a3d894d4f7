//! The profiling backend: its FLOP counts against the formulas of its documentation, and
//! its per-operation times per stage.

use std::sync::Arc;

use godeform_gpu::profile::{Counting, Profiler};
use godeform_gpu::{Attention, Backend, Cpu, Matmul};

fn ramp(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * 7919) % 23) as f32 * 0.05 - 0.5)
        .collect()
}

#[test]
fn flops_follow_the_documented_formulas() -> godeform_gpu::Result<()> {
    for timing in [false, true] {
        let c = match timing {
            true => Counting::timing(Arc::new(Cpu)),
            false => Counting::new(Arc::new(Cpu)),
        };
        let (m, k, n) = (5, 7, 3);
        let a = c.upload(&ramp(m * k), &[m, k])?;
        let b = c.upload(&ramp(k * n), &[k, n])?;
        c.matmul(&a, &b, None, Matmul::default())?;
        assert_eq!(c.flops(), (2 * m * n * k) as u64);
        let (batch, heads, nq, nk, dq, dv) = (2, 3, 4, 6, 2, 5);
        let q = c.upload(&ramp(batch * nq * heads * dq), &[batch, nq, heads * dq])?;
        let kk = c.upload(&ramp(batch * nk * heads * dq), &[batch, nk, heads * dq])?;
        let v = c.upload(&ramp(batch * nk * heads * dv), &[batch, nk, heads * dv])?;
        let spec = Attention { heads, scale: None };
        c.attention(&q, &kk, &v, None, spec)?;
        let attention = 2 * batch * heads * nq * nk * (dq + dv);
        assert_eq!(c.flops(), (2 * m * n * k + attention) as u64);
    }
    Ok(())
}

#[test]
fn each_stage_lists_the_operations_it_ran() -> godeform_gpu::Result<()> {
    let counter = Arc::new(Counting::timing(Arc::new(Cpu)));
    let profiler = Profiler::new(counter.clone());
    let x = counter.upload(&ramp(64 * 32), &[64, 32])?;
    let w = counter.upload(&ramp(32 * 32), &[32, 32])?;
    profiler.start()?;
    for _ in 0..3 {
        counter.matmul(&x, &w, None, Matmul::default())?;
    }
    counter.add(&x, &x)?;
    profiler.mark("first")?;
    counter.softmax(&x)?;
    profiler.mark("second")?;
    counter.matmul(&x, &w, None, Matmul::default())?;
    profiler.mark("first")?;
    let stages = profiler.take();
    assert_eq!(stages.len(), 2);
    let calls = |stage: usize| -> Vec<(&str, u64)> {
        let mut c: Vec<(&str, u64)> = stages[stage].ops.iter().map(|o| (o.op, o.calls)).collect();
        c.sort();
        c
    };
    assert_eq!(calls(0), [("add", 1), ("matmul", 4)]);
    assert_eq!(calls(1), [("softmax", 1)]);
    for s in &stages {
        let ops: f64 = s.ops.iter().map(|o| o.seconds).sum();
        assert!(
            ops > 0.0 && ops <= s.seconds,
            "{}: {ops} s of {} s",
            s.stage,
            s.seconds
        );
        assert!(s.ops.windows(2).all(|w| w[0].seconds >= w[1].seconds));
    }
    assert_eq!(counter.op_times().iter().map(|o| o.calls).sum::<u64>(), 6);
    Ok(())
}

#[test]
fn without_timing_no_operation_is_listed() -> godeform_gpu::Result<()> {
    let counter = Arc::new(Counting::new(Arc::new(Cpu)));
    let profiler = Profiler::new(counter.clone());
    let x = counter.upload(&ramp(8 * 4), &[8, 4])?;
    profiler.start()?;
    counter.softmax(&x)?;
    profiler.mark("only")?;
    let stages = profiler.take();
    assert_eq!(stages.len(), 1);
    assert!(stages[0].ops.is_empty() && counter.op_times().is_empty());
    Ok(())
}
