//! What the hot paths allocate once their storage exists (issue 6's target 3, and the README):
//! the Riccati sweeps of an LQ problem at HyQ's sizes nothing; an iteration of the solver on one
//! thread no per-stage storage, only a few lists of its tasks (references into the workspace), as
//! many for 48 stages as for 12; the NMPC loop's cycle likewise, its feedback phase included. A
//! counting global allocator counts the allocations of the
//! measuring thread only, so tests running beside it on other threads do not disturb the count.

mod common;

use common::{random_lq, LinearModel, Rng};
use gnms_solver::lq::{backward_sweep, forward_sweep, LqSolution};
use gnms_solver::{
    InitialGuess, Integrated, IntegratorSettings, LineSearch, Nmpc, NmpcSettings, Problem,
    QuadraticTrackingCost, Scheme, Sensitivity, Settings, Solver, Stationary, Variant,
};
use nalgebra::{SMatrix, SVector};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting on threads that armed [`COUNT`].
struct Counting;

thread_local! {
    /// Allocations on this thread since [`allocations`] armed it; `None` when not counting.
    static COUNT: Cell<Option<usize>> = const { Cell::new(None) };
}

fn count_one() {
    // `try_with`: the allocator also runs while thread-locals are torn down.
    let _ = COUNT.try_with(|c| {
        if let Some(n) = c.get() {
            c.set(Some(n + 1));
        }
    });
}

// SAFETY: every call goes straight to the system allocator with the caller's arguments.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_one();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// How many allocations `f` made on this thread.
fn allocations(f: impl FnOnce()) -> usize {
    COUNT.with(|c| c.set(Some(0)));
    f();
    COUNT.with(|c| c.replace(None)).unwrap_or(0)
}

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

/// Allocations per iteration of a HyQ-sized linear model under a tracking cost on one thread, for
/// each discretisation the HyQ benchmarks use and two variants, after the first iteration (which
/// may size what the solver keeps between iterations).
fn per_iteration(stages: usize) -> Vec<(String, usize)> {
    const NX: usize = 36;
    const NU: usize = 12;
    let dt = 0.004;
    let mut rng = Rng(11);
    let model = LinearModel::<NX, NU> {
        a: rng.matrix::<NX, NX>(0.5) - SMatrix::identity() * 2.0,
        b: rng.matrix(1.0),
    };
    let cost = QuadraticTrackingCost::<NX, NU>::time_invariant(
        stages,
        dt,
        SVector::zeros(),
        SVector::zeros(),
        SMatrix::identity(),
        SMatrix::identity() * 0.1,
        rng.matrix(1.0),
        SMatrix::identity() * 10.0,
    )
    .unwrap();
    let implicit = IntegratorSettings {
        scheme: Scheme::LinearImplicitEuler,
        substeps: 1,
        dt,
        sensitivity: Sensitivity::BackwardEulerApprox,
    };
    let explicit = IntegratorSettings {
        scheme: Scheme::Euler,
        substeps: 4,
        dt,
        sensitivity: Sensitivity::BackwardEulerApprox,
    };
    let x0: SVector<f64, NX> = rng.matrix(1.0);
    let guess = InitialGuess::<NX, NU> {
        x: vec![x0; stages + 1],
        u: vec![SVector::zeros(); stages],
        feedback: None,
    };
    let mut counts = Vec::new();
    for (integrator, what) in [
        (implicit, "implicit Euler x1"),
        (explicit, "backward-Euler Euler x4"),
        (IntegratorSettings::rk4(dt), "RK4 exact"),
    ] {
        for (variant, line_search) in [
            (Variant::ilqr_gnms(3), LineSearch::FullStep),
            (Variant::gnms(), LineSearch::default()),
        ] {
            let problem = Problem {
                dynamics: Integrated::new(model.clone(), integrator).unwrap(),
                cost: cost.clone(),
                x0,
                stages,
            };
            let settings = Settings {
                variant,
                line_search,
                threads: 1,
                max_iterations: 10,
                ..Settings::default()
            };
            let mut solver = Solver::new(problem, settings).unwrap();
            solver.initialize(&guess).unwrap();
            solver.iterate().unwrap();
            let n = allocations(|| {
                for _ in 0..3 {
                    solver.iterate().unwrap();
                }
            });
            counts.push((format!("{what}, {variant}"), n / 3));
        }
    }
    counts
}

#[test]
fn solver_iterations_allocate_no_per_stage_storage() {
    let (short, long) = (per_iteration(12), per_iteration(48));
    for ((what, a), (_, b)) in short.iter().zip(&long) {
        assert_eq!(
            a, b,
            "{what}: allocations per iteration for 12 and for 48 stages"
        );
        assert!(*a <= 12, "{what}: {a} allocations per iteration");
    }
}

/// Allocations per NMPC cycle (shift, preparation, feedback) on one thread, and in the feedback
/// phase alone, after a first cycle, for HyQ's sizes with the implicit Euler of the benchmarks.
fn per_cycle(stages: usize) -> (usize, usize) {
    const NX: usize = 36;
    const NU: usize = 12;
    let dt = 0.004;
    let mut rng = Rng(13);
    let model = LinearModel::<NX, NU> {
        a: rng.matrix::<NX, NX>(0.5) - SMatrix::identity() * 2.0,
        b: rng.matrix(1.0),
    };
    let integrator = IntegratorSettings {
        scheme: Scheme::LinearImplicitEuler,
        substeps: 1,
        dt,
        sensitivity: Sensitivity::BackwardEulerApprox,
    };
    let cost = QuadraticTrackingCost::<NX, NU>::time_invariant(
        stages,
        dt,
        SVector::zeros(),
        SVector::zeros(),
        SMatrix::identity(),
        SMatrix::identity() * 0.1,
        SVector::zeros(),
        SMatrix::identity() * 10.0,
    )
    .unwrap();
    let problem = Problem {
        dynamics: Integrated::new(model, integrator).unwrap(),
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
    let x0: SVector<f64, NX> = rng.matrix(1.0);
    mpc.warm_start(&InitialGuess {
        x: vec![x0; stages + 1],
        u: vec![SVector::zeros(); stages],
        feedback: None,
    })
    .unwrap();
    // One cycle: the allocations of its shift and preparation, and of its feedback phase.
    let cycle = |mpc: &mut Nmpc<_, _, NX, NU>, shift: usize| {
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
