//! What the hot paths allocate once their storage exists (issue 6's target 3, and the README):
//! the Riccati sweeps of an LQ problem at HyQ's sizes nothing; an iteration of the solver on one
//! thread no per-stage storage, only a few lists of its tasks (references into the workspace), as
//! many for 48 stages as for 12; the NMPC loop's cycle likewise, its feedback phase included. The
//! counting allocator (`counting`) counts the measuring thread's allocations only, so tests
//! running beside it on other threads do not disturb the count; `allocation_free_threads` counts
//! a two-thread iteration on every thread.

mod common;
mod counting;

use common::{random_lq, Rng};
use counting::{allocations, assert_per_stage_free, hyq_sized, implicit_euler, per_iteration};
use gnms_solver::lq::{backward_sweep, forward_sweep, LqSolution};
use gnms_solver::{InitialGuess, Integrated, Nmpc, NmpcSettings, Problem, Stationary, Variant};
use nalgebra::SVector;

#[test]
fn the_counter_sees_an_allocation() {
    // Otherwise every zero below would hold trivially.
    let n = allocations(|| drop(std::hint::black_box(vec![1.0f64; 100])));
    assert_eq!(n, 1);
}

#[test]
fn riccati_sweeps_at_hyq_sizes_allocate_nothing() {
    let mut rng = Rng(5);
    for factored in [false, true] {
        let mut p = random_lq::<36, 12>(&mut rng, 16);
        p.b_through_a.iter_mut().for_each(|t| *t = factored);
        let mut sol = LqSolution::zeros(16);
        let n = allocations(|| {
            backward_sweep(&p, &mut sol).unwrap();
            forward_sweep(&p, &mut sol);
        });
        assert_eq!(n, 0, "B = A G form: {factored}");
        assert!(
            sol.du.iter().any(|v| v.norm() > 0.0),
            "the sweeps did something"
        );
    }
}

#[test]
fn solver_iterations_allocate_no_per_stage_storage() {
    let count: fn(&mut dyn FnMut()) -> usize = |f| allocations(f);
    let (short, long) = (per_iteration(12, 1, count), per_iteration(48, 1, count));
    assert_per_stage_free(&short, &long, 12);
}

/// Allocations per NMPC cycle (shift, preparation, feedback) on one thread, and in the feedback
/// phase alone, after a first cycle, for HyQ's sizes with the implicit Euler of the benchmarks.
fn per_cycle(stages: usize) -> (usize, usize) {
    let (model, cost, mut rng) = hyq_sized(stages, 13);
    let problem = Problem {
        dynamics: Integrated::new(model, implicit_euler()).unwrap(),
        cost: Stationary(cost),
        x0: SVector::zeros(),
        stages,
    };
    let settings = NmpcSettings {
        variant: Variant::ilqr_gnms(3),
        iterations_per_cycle: 2,
        step: 1.0,
        threads: 1,
    };
    let mut mpc = Nmpc::new(problem, settings).unwrap();
    let x0: SVector<f64, 36> = rng.matrix(1.0);
    mpc.warm_start(&InitialGuess {
        x: vec![x0; stages + 1],
        u: vec![SVector::zeros(); stages],
        feedback: None,
    })
    .unwrap();
    // One cycle: the allocations of its shift and preparation, and of its feedback phase.
    let cycle = |mpc: &mut Nmpc<_, _, 36, 12>, shift: usize| {
        let prepare = allocations(|| {
            mpc.shift(shift).unwrap();
            mpc.prepare().unwrap();
        });
        let feedback = allocations(|| {
            mpc.feedback(&x0).unwrap();
        });
        (prepare, feedback)
    };
    cycle(&mut mpc, 0);
    let (mut prepare, mut feedback) = (0, 0);
    for _ in 0..3 {
        let (p, f) = cycle(&mut mpc, 1);
        (prepare, feedback) = (prepare + p, feedback + f);
    }
    ((prepare + feedback) / 3, feedback / 3)
}

#[test]
fn nmpc_cycles_allocate_no_per_stage_storage() {
    let (short, long) = (per_cycle(12), per_cycle(48));
    assert_eq!(
        short, long,
        "allocations per cycle and per feedback phase, 12 and 48 stages"
    );
    assert!(short.0 <= 24, "{} allocations per cycle", short.0);
}
