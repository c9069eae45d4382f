//! Rust step latency of the grasp-termination controller (no harness: prints
//! the median ns per step over several runs; run by benches/bench_controller.py).
//!
//! `cargo bench --bench controller_step`

use std::hint::black_box;
use std::time::Instant;

use zerotouch::control::{ControllerConfig, State, TerminationController};

const STEPS: usize = 2_000_000;
const RUNS: usize = 7;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// ns per `step` call while closing (the decision path taken every tick).
fn closing_ns() -> f64 {
    let mut ctl = TerminationController::new(ControllerConfig {
        step: 1e-4,
        closed_position: 1.0,
        ..ControllerConfig::default()
    })
    .expect("valid config");
    ctl.step(0.0, -2.0, 0.0);
    ctl.start_closing();
    let runs = (0..RUNS)
        .map(|_| {
            let start = Instant::now();
            let mut acc = 0.0;
            for i in 0..STEPS {
                // F̂z stays above the target: every call issues a closing command.
                let g = black_box(0.25 + (i & 1023) as f64 * 1e-6);
                acc += ctl.step(black_box(-1.0), black_box(f64::NAN), g);
            }
            black_box(acc);
            start.elapsed().as_nanos() as f64 / STEPS as f64
        })
        .collect();
    assert_eq!(ctl.state(), State::Closing);
    median(runs)
}

/// ns per step over grasp cycles: approach (10 frames), closing until the
/// target, holding, reset every 60 frames; amortises start_closing, the median
/// and the transitions.
fn cycle_ns() -> f64 {
    let mut ctl = TerminationController::new(ControllerConfig {
        step: 0.01,
        closed_position: 1.0,
        confirm_frames: 2,
        slip_margin: Some(0.5),
        timeout_steps: Some(500),
        ..ControllerConfig::default()
    })
    .expect("valid config");
    let runs = (0..RUNS)
        .map(|_| {
            let start = Instant::now();
            let mut acc = 0.0;
            let mut g = 0.0;
            let mut t = 0usize;
            for _ in 0..STEPS {
                if t == 10 {
                    ctl.start_closing();
                }
                let fz = if t < 10 { 0.0 } else { -(g * 10.0) };
                let fs = -2.0 - (t % 7) as f64 * 0.1;
                g = ctl.step(black_box(fz), black_box(fs), black_box(g));
                acc += g;
                t += 1;
                if t == 60 {
                    ctl.reset();
                    g = 0.0;
                    t = 0;
                }
            }
            black_box(acc);
            start.elapsed().as_nanos() as f64 / STEPS as f64
        })
        .collect();
    median(runs)
}

fn main() {
    println!("rust_step_closing_ns {:.2}", closing_ns());
    println!("rust_step_cycle_ns {:.2}", cycle_ns());
}
