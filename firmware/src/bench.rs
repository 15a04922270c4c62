//! The cost of one step with no link in the way: `steps` policy steps over pseudo-random
//! tokens, timed with SysTick running free (under QEMU's `-icount shift=0` one nanosecond is
//! one emulated instruction: an instruction count, not cycles, to within one SysTick count,
//! 40 / 31 instructions, per timed interval). Only `begin_frame`, `push` and `step` are timed;
//! making the tokens is not; the frame's streaming (`stream_ns`: the projector's per-token
//! work) is also reported apart from the whole. Prints one line per step and a summary over semihosting, with the
//! number of f16 values the kernels widen differently from `half` (0 expected). Before the
//! steps: the on-target check of the int8 kernels against their portable twins
//! (`bench int8_check ...`: mismatches and bound violations, 0 expected), the same for the
//! attention's float kernels (`bench attention_check ...`: Helium's on the M55, none on the
//! M7; bound violations and blocking mismatches, 0 expected), and one timed GEMV
//! of the first GRU layer's `W_hh` (`bench gru_gemv ...`: 3H x H, the shape that dominates a
//! step), in whatever dtype the blob has.

use cortex_m_semihosting::hprintln;
use policy_core::{Episode, Features, Model, Odometry, PolarGoal};

use crate::clock::Clock;
use crate::stack::StackMeter;

/// Largest embedding the benchmark's token buffer takes.
const MAX_EMBED: usize = 1024;

pub fn run(
    model: &Model<'_>,
    scratch: &mut [f32],
    hidden: &mut [f32],
    clock: &mut Clock,
    stack: &StackMeter,
    steps: u32,
) {
    let c = *model.config();
    let e = c.embed_dim;
    let Ok(mut episode) = Episode::new(&c, hidden) else {
        hprintln!("bench: no episode for this config");
        return;
    };
    if episode.start(PolarGoal { r: 5.0, phi: 0.0 }).is_err() || e > MAX_EMBED {
        hprintln!("bench: cannot run this config");
        return;
    }
    // Not timed: every f16 through the kernels' conversion (the FPU's, where it has one).
    let widening_mismatches = policy_core::bench_support::f16_widening_mismatches();
    let check = policy_core::bench_support::int8_kernel_check();
    hprintln!(
        "bench int8_check kernels={} outputs={} mismatches={} beyond_bound={}",
        check.kernels,
        check.outputs,
        check.mismatches,
        check.beyond_bound
    );
    let att = policy_core::bench_support::attention_kernel_check();
    hprintln!(
        "bench attention_check kernels={} outputs={} beyond_bound={} blocking_mismatches={} exp_max_ulp={}",
        att.kernels,
        att.outputs,
        att.beyond_bound,
        att.blocking_mismatches,
        att.exp_max_ulp
    );
    hprintln!("bench backend {}", policy_core::backend());
    clock.free_running();
    gru_gemv(model, scratch, clock);
    let mut token = [0f32; MAX_EMBED];
    let mut state = 0x2545_F491u32;
    let (mut total, mut min, mut max) = (0u64, u64::MAX, 0u64);
    // The frame's streaming (`begin_frame` and the pushes: the projector's per-token work) and
    // the step (the projector's finish, the GRU, the heads), apart.
    let (mut stream_total, mut step_total) = (0u64, 0u64);
    for k in 0..steps {
        let mut ns = 0u64;
        let t0 = clock.ticks();
        let Ok(mut frame) = model.begin_frame(scratch) else {
            hprintln!("bench: begin_frame refused");
            return;
        };
        ns += clock.ticks_to_ns(t0, clock.ticks());
        for _ in 0..c.tokens {
            for v in token[..e].iter_mut() {
                // xorshift32, mapped to [-2, 2): ViT-like magnitudes.
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                *v = (state >> 8) as f32 / (1u32 << 22) as f32 - 2.0;
            }
            let t = clock.ticks();
            let pushed = frame.push(Features::F32(&token[..e]));
            ns += clock.ticks_to_ns(t, clock.ticks());
            if pushed.is_err() {
                hprintln!("bench: push refused");
                return;
            }
        }
        let stream_ns = ns;
        let t = clock.ticks();
        let out = frame.step(&mut episode, &Odometry::default());
        ns += clock.ticks_to_ns(t, clock.ticks());
        let Ok(out) = out else {
            hprintln!("bench: step refused");
            return;
        };
        hprintln!(
            "bench step {} ns={} stream_ns={} action={}",
            k,
            ns,
            stream_ns,
            out.action
        );
        stream_total += stream_ns;
        step_total += ns - stream_ns;
        total += ns;
        min = min.min(ns);
        max = max.max(ns);
    }
    let mean = |t: u64| t / u64::from(steps.max(1));
    hprintln!(
        "bench steps={} ns_min={} ns_mean={} ns_max={} stream_ns_mean={} step_ns_mean={} stack_high_water={} f16_widening_mismatches={}",
        steps,
        min,
        mean(total),
        max,
        mean(stream_total),
        mean(step_total),
        stack.high_water(),
        widening_mismatches
    );
}

/// One GEMV of the first GRU layer's `W_hh` over a pseudo-random `x` (in the scratch), timed.
fn gru_gemv(model: &Model<'_>, scratch: &mut [f32], clock: &mut Clock) {
    let h = model.config().hidden_size;
    let Some((x, rest)) = scratch.split_at_mut_checked(h) else {
        hprintln!("bench gru_gemv: scratch too small");
        return;
    };
    let Some(y) = rest.get_mut(..3 * h) else {
        hprintln!("bench gru_gemv: scratch too small");
        return;
    };
    let mut state = 0x1234_5679u32;
    for v in x.iter_mut() {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        *v = (state >> 8) as f32 / (1u32 << 23) as f32 - 1.0;
    }
    let t = clock.ticks();
    let (rows, cols) = policy_core::bench_support::gru_hidden_gemv(model, x, y);
    let ns = clock.ticks_to_ns(t, clock.ticks());
    hprintln!(
        "bench gru_gemv rows={} cols={} macs={} ns={} y0={}",
        rows,
        cols,
        rows * cols,
        ns,
        y.first().copied().unwrap_or(0.0)
    );
}
