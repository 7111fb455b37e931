//! Fig. 7 (Sec. IV-D): HyQ trotting under NMPC in closed loop, for iLQR, GNMS, GNMS(25) and
//! iLQR-GNMS(25): accumulated intermediate cost relative to iLQR and the average NMPC frequency.
//!
//! Setting: MPC dt = 4 ms (RK4 with 3 sub-steps, backward-Euler sensitivities: one Jacobian per
//! stage), N = 125 (0.5 s), one full Gauss-Newton iteration per cycle, the rollouts, sensitivities and
//! cost models on all cores; the plant is the same model with RK4 at 4 steps per 1 ms control tick
//! ([`super::plant`], which also documents the simulated real-time clock).
//!
//! The task (Sec. IV-C/D: "the trotting gait from Section IV-B is now considered in a tracking MPC
//! problem"): the trot of [`super::trot`] is optimised offline on the controller's own discrete model
//! ([`optimise_reference`]), one steady gait period of it is tiled without end ([`TrotReference`]),
//! and the controller tracks that dynamically consistent x*, u* ([`RecedingTrot::tracking`]); the stages a
//! shift brings in start on the reference ([`gnms_solver::RecedingCost::tail_guess`]). The receding
//! version of the fig4 cost itself, with its time-varying joint references, remains as
//! [`Fig7Task::JointReference`]: one full step per cycle does not contract on it (README). Every
//! algorithm starts from the same state (the settled stand) and from the same controller state
//! ([`initial_solution`]: the first horizon solved offline, as a robot would before switching the
//! controller on).
//!
//! Fell: the trunk lower than [`Fig7Config::fall_height`] or rolled/pitched beyond
//! [`Fig7Config::fall_tilt`]; the run then stops and its cost covers the simulated part only.
//! mpc_hz = 1000 / mean(cycle_ms), cycle_ms the measured computation of one cycle (shift + prepare +
//! feedback): the rate the controller sustains on this machine, as the paper's "average MPC frequency".

use super::plant::{simulate, Clock, PlantModel, SimConfig, SimResult, TaskCost};
use super::trot::{self, joint_reference, Control, Stand, State, NU, NX, OMEGA, Q, W_TORQUE};
use gnms_solver::{
    Cost, InitialGuess, Integrated, IntegratorSettings, Nmpc, NmpcError, NmpcSettings, Problem,
    RecedingCost, Scheme, Sensitivity, Settings, Solver, SolverError, StageHessian, StageQuadratic,
    TerminalQuadratic, Variant,
};
use plotters::prelude::*;
use std::path::Path;

/// Errors of the experiment.
#[derive(Debug, thiserror::Error)]
pub enum Fig7Error {
    #[error(transparent)]
    Trot(#[from] trot::TrotError),
    #[error("NMPC: {0}")]
    Nmpc(#[from] NmpcError),
    #[error("solver: {0}")]
    Solver(#[from] SolverError),
    #[error("integrator: {0}")]
    Integrator(#[from] gnms_solver::IntegratorError),
    #[error("cannot write {path}: {msg}")]
    Io { path: String, msg: String },
    #[error("plot {path}: {msg}")]
    Plot { path: String, msg: String },
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("bad option {name} = {value}: {why}")]
    Option {
        name: &'static str,
        value: String,
        why: &'static str,
    },
}

/// Settings of the experiment (defaults: the paper's).
#[derive(Debug, Clone, PartialEq)]
pub struct Fig7Config {
    /// Simulated seconds per algorithm (paper: 18).
    pub duration: f64,
    /// MPC stage length (paper: 4 ms).
    pub dt: f64,
    /// MPC horizon N (paper: 125).
    pub stages: usize,
    /// Sub-steps per MPC stage in the controller's model: 7 Euler steps (0.57 ms), the fewest with
    /// which the closed-loop trot stays up under all four algorithms for the 18 s (with 6, iLQR
    /// diverges; RK4 needs 3, i.e. 12 f evaluations against 7; README).
    pub substeps: usize,
    /// The scheme of those sub-steps.
    pub scheme: Scheme,
    /// The controller's sensitivities: by default A = (I - dt A_c)^-1, B = A dt B_c (one Jacobian per
    /// stage, the toolbox's default); exact ones (the sensitivity ODE through every sub-step, 4 K
    /// Jacobians per stage) make the cycle about 6x slower, and A = I + dt A_c diverges (README).
    pub sensitivity: Sensitivity,
    /// RK4 steps of the plant per 1 ms control tick.
    pub plant_substeps: usize,
    pub threads: usize,
    /// Plant trunk mass / model trunk mass (1: no mismatch).
    pub mass_scale: f64,
    pub algorithms: Vec<Variant>,
    pub iterations_per_cycle: usize,
    /// Step fraction per NMPC iteration (1: the paper's full step).
    pub step: f64,
    /// Iteration limit of the offline solve of the first horizon ([`initial_solution`]).
    pub warmup_iterations: usize,
    pub fall_height: f64,
    pub fall_tilt: f64,
    /// Show a progress bar.
    pub progress: bool,
    /// How the controller's computation time is charged (default: measured).
    pub clock: Clock,
    /// What the controller is asked to do.
    pub task: Fig7Task,
    /// Tracking task: weight of the torque deviation from u* (times dt), [`TRACK_W_TORQUE`] by default.
    pub torque_weight: f64,
    /// Iteration limit of the offline trot optimisation that provides x*, u* ([`optimise_reference`]).
    /// Every iLQR iterate is a rollout, so even a few iterations give a dynamically consistent
    /// reference (the tests use that).
    pub reference_iterations: usize,
    /// Horizon of that optimisation, s ([`REFERENCE_DURATION`]); it must contain the tiled period.
    pub reference_duration: f64,
    /// Tracking task: pad the shifted horizon from the reference (true) or by holding the last entries
    /// as the Control Toolbox does (false, a comparison: GNMS diverges then, README).
    pub reference_tail: bool,
}

/// The closed-loop task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fig7Task {
    /// The experiment: track the trot optimised offline (x*, u*), tiled periodically ([`RecedingTrot::tracking`]).
    Tracking,
    /// The trot's time-varying joint references with the fig4 weights, made receding ([`RecedingTrot::new`]):
    /// a motion the full Gauss-Newton step does not fit from one cycle to the next (README).
    JointReference,
    /// Hold the stand with the fig4 weights: a balance check of the loop.
    Stand,
}

impl Default for Fig7Config {
    fn default() -> Self {
        Self {
            duration: 18.0,
            dt: 0.004,
            stages: 125,
            substeps: 7,
            scheme: Scheme::Euler,
            sensitivity: Sensitivity::BackwardEulerApprox,
            plant_substeps: 4,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            mass_scale: 1.0,
            algorithms: vec![
                Variant::ilqr(),
                Variant::gnms(),
                Variant::gnms_m(25),
                Variant::ilqr_gnms(25),
            ],
            iterations_per_cycle: 1,
            step: 1.0,
            warmup_iterations: 30,
            fall_height: 0.35,
            fall_tilt: 0.8,
            progress: true,
            task: Fig7Task::Tracking,
            torque_weight: TRACK_W_TORQUE,
            reference_iterations: 100,
            reference_duration: REFERENCE_DURATION,
            reference_tail: true,
            clock: Clock::Measured,
        }
    }
}

/// One run in summary.json (the fields of issue 5, no more).
#[derive(Debug, Clone, serde::Serialize)]
pub struct CycleMs {
    pub median: f64,
    pub p99: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Fig7Run {
    pub algorithm: String,
    pub relative_cost: f64,
    pub mpc_hz: f64,
    pub cycle_ms: CycleMs,
    pub threads: usize,
    pub fell: bool,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Fig7Summary {
    pub experiment: &'static str,
    pub runs: Vec<Fig7Run>,
}

/// Where the receding cost's references come from at absolute stage j of the endless task.
#[derive(Debug, Clone)]
enum Target {
    /// The trot's time-varying joint references (`trot`) or the stand throughout, zero velocities,
    /// the stand's torques.
    Joint {
        stand: Box<Stand>,
        dt: f64,
        trot: bool,
    },
    /// The trot optimised offline, tiled ([`TrotReference`]).
    Tracking(std::sync::Arc<TrotReference>),
}

impl Target {
    fn state(&self, j: u64) -> State {
        match self {
            Target::Joint { stand, dt, trot } => {
                let mut xr = stand.x;
                let end = if *trot { f64::INFINITY } else { 0.0 };
                let q = joint_reference(&stand.x.as_slice()[Q..Q + 12], j as f64 * dt, end);
                xr.fixed_rows_mut::<12>(Q).copy_from_slice(&q);
                for i in OMEGA..NX {
                    xr[i] = 0.0;
                }
                xr
            }
            Target::Tracking(r) => *r.state(j),
        }
    }

    fn control(&self, j: u64) -> Control {
        match self {
            Target::Joint { stand, .. } => stand.u,
            Target::Tracking(r) => *r.control(j),
        }
    }
}

/// The controller's receding cost: stage n of the horizon is absolute stage `start + n` of an endless
/// task, l_j = dt/2 (|x - x^r_j|²_Q + |u - u^r_j|²_R) with the fig4 running weights Q ([`super::trot`])
/// and terminal 1/2 |x_N - x^r_N|²_{Q_N} with the fig4 final weights. Three tasks differ only in the
/// references: the tracking task of Fig. 7 (x*, u* of the trot optimised offline, tiled:
/// [`Self::tracking`]), the trot's joint references ([`Self::new`]) and the stand ([`Self::standing`]).
#[derive(Debug, Clone)]
pub struct RecedingTrot {
    target: Target,
    stages: usize,
    start: u64,
    q_run: State,
    r_run: f64,
    q_final: State,
    /// The references of the current horizon: N + 1 states, N controls.
    x_ref: Vec<State>,
    u_ref: Vec<Control>,
    /// Whether [`RecedingCost::tail_guess`] offers the references (tracking task only).
    offer_tail: bool,
}

impl RecedingTrot {
    fn with_target(target: Target, dt: f64, stages: usize, torque_weight: f64) -> Self {
        let (q, qf) = trot::weights();
        let offer_tail = matches!(target, Target::Tracking(_));
        let mut c = Self {
            target,
            stages,
            start: 0,
            q_run: q * dt,
            r_run: torque_weight * dt,
            q_final: qf,
            x_ref: Vec::with_capacity(stages + 1),
            u_ref: Vec::with_capacity(stages),
            offer_tail,
        };
        c.refresh();
        c
    }

    /// The trot's time-varying joint references with the fig4 weights (the gait never ends).
    pub fn new(stand: Stand, dt: f64, stages: usize) -> Self {
        let target = Target::Joint {
            stand: Box::new(stand),
            dt,
            trot: true,
        };
        Self::with_target(target, dt, stages, W_TORQUE)
    }

    /// The same cost with the stand's joint posture as the reference at all times: standing balance.
    pub fn standing(stand: Stand, dt: f64, stages: usize) -> Self {
        let target = Target::Joint {
            stand: Box::new(stand),
            dt,
            trot: false,
        };
        Self::with_target(target, dt, stages, W_TORQUE)
    }

    /// The tracking task of Fig. 7: toward the endless reference trot, R = `torque_weight`.
    pub fn tracking(
        reference: std::sync::Arc<TrotReference>,
        dt: f64,
        stages: usize,
        torque_weight: f64,
    ) -> Self {
        Self::with_target(Target::Tracking(reference), dt, stages, torque_weight)
    }

    /// The reference state at absolute stage j.
    pub fn reference(&self, j: u64) -> State {
        self.target.state(j)
    }

    fn refresh(&mut self) {
        self.x_ref.clear();
        self.u_ref.clear();
        for n in 0..=self.stages as u64 {
            self.x_ref.push(self.target.state(self.start + n));
        }
        for n in 0..self.stages as u64 {
            self.u_ref.push(self.target.control(self.start + n));
        }
    }

    fn running_at(&self, xr: &State, ur: &Control, x: &State, u: &Control) -> f64 {
        let (ex, eu) = (x - xr, u - ur);
        0.5 * (ex.component_mul(&self.q_run).dot(&ex) + self.r_run * eu.norm_squared())
    }
}

impl Cost<NX, NU> for RecedingTrot {
    fn stage(&self, n: usize, x: &State, u: &Control) -> f64 {
        self.running_at(&self.x_ref[n], &self.u_ref[n], x, u)
    }

    fn stage_quadratic(
        &self,
        n: usize,
        x: &State,
        u: &Control,
        out: &mut StageQuadratic<NX, NU>,
        hess: Option<&mut StageHessian<NX, NU>>,
    ) {
        let ex = x - self.x_ref[n];
        let eu = u - self.u_ref[n];
        out.q_x = ex.component_mul(&self.q_run);
        out.q_u = eu * self.r_run;
        out.q = 0.5 * (out.q_x.dot(&ex) + out.q_u.dot(&eu));
        if let Some(h) = hess {
            h.hess_xx = nalgebra::SMatrix::from_diagonal(&self.q_run);
            h.hess_uu = nalgebra::SMatrix::identity() * self.r_run;
            h.hess_ux.fill(0.0);
        }
    }

    /// The running weights are the same at every stage and moment.
    fn constant_hessian(&self) -> bool {
        true
    }

    fn terminal(&self, x: &State) -> f64 {
        let e = x - self.x_ref[self.stages];
        0.5 * e.component_mul(&self.q_final).dot(&e)
    }

    fn terminal_quadratic(&self, x: &State, out: &mut TerminalQuadratic<NX>) {
        let e = x - self.x_ref[self.stages];
        out.q_x = e.component_mul(&self.q_final);
        out.q = 0.5 * out.q_x.dot(&e);
        out.hess_xx = nalgebra::SMatrix::from_diagonal(&self.q_final);
    }

    fn stages(&self) -> Option<usize> {
        Some(self.stages)
    }
}

impl RecedingCost<NX, NU> for RecedingTrot {
    fn advance(&mut self, stages: usize) {
        self.start += stages as u64;
        self.refresh();
    }

    /// For the tracking task the stages a shift brings in start on the reference trot (holding the
    /// last state instead would start them mid-swing with the feet frozen, which one full step does
    /// not repair).
    fn tail_guess(&self) -> Option<(&[State], &[Control])> {
        self.offer_tail.then_some((&self.x_ref, &self.u_ref))
    }
}

impl TaskCost for RecedingTrot {
    fn running(&self, stage: u64, x: &State, u: &Control) -> f64 {
        self.running_at(&self.target.state(stage), &self.target.control(stage), x, u)
    }

    fn joint_reference(&self, stage: u64) -> [f64; 12] {
        let r = self.target.state(stage);
        let mut q = [0.0; 12];
        q.copy_from_slice(&r.as_slice()[Q..Q + 12]);
        q
    }
}

/// Tracking task: torque weight (times dt) on u - u*(t), the fig4 weight: on the consistent reference
/// the full step contracts with it (a larger one, 0.2 or 1, changes nothing there; README).
pub const TRACK_W_TORQUE: f64 = W_TORQUE;
/// Duration of the trot optimised offline for the tracking reference: the stand, four gait periods and
/// the final stand.
pub const REFERENCE_DURATION: f64 = 2.2;
/// The gait period tiled after the start: the second one (t in [0.7, 1.2) s), away from the start and
/// from the final stand of the offline horizon.
pub const REFERENCE_PERIOD_INDEX: usize = 1;

/// The trot optimised offline on the controller's own discrete model (the fig4 cost and guess over
/// [`REFERENCE_DURATION`] with the controller's stage length and sub-steps, iLQR with the line search as
/// fig5's reference), extended without end by repeating one steady gait period: stage j < a + P is the
/// optimised stage j, later stages are a + (j - a) mod P. Dynamically consistent except at the seams
/// of the tiling, where the reference jumps by [`Self::seam`].
#[derive(Debug, Clone)]
pub struct TrotReference {
    pub stand: Stand,
    pub x: Vec<State>,
    pub u: Vec<Control>,
    /// First stage a of the tiled period.
    pub periodic_from: usize,
    /// Stages P of one gait period.
    pub period: usize,
    /// max_i |x*_{a+P} - x*_a|_i: the jump at each seam.
    pub seam: f64,
    pub cost: f64,
    pub status: gnms_solver::Status,
    pub iterations: usize,
}

impl TrotReference {
    fn index(&self, j: u64) -> usize {
        let (a, p) = (self.periodic_from as u64, self.period as u64);
        if j < a + p {
            j as usize
        } else {
            (a + (j - a) % p) as usize
        }
    }

    /// x*(t_j) of the endless trot.
    pub fn state(&self, j: u64) -> &State {
        &self.x[self.index(j)]
    }

    /// u*(t_j) of the endless trot.
    pub fn control(&self, j: u64) -> &Control {
        &self.u[self.index(j)]
    }
}

/// Optimises the reference trot of [`TrotReference`] for the controller's discretisation in `config`
/// (with exact sensitivities: they change the iterations, not the solution; the linearly implicit
/// Euler has none and takes the backward-Euler ones, its Jacobian up to second derivatives of f).
pub fn optimise_reference(config: &Fig7Config, stand: &Stand) -> Result<TrotReference, Fig7Error> {
    let mut exact = config.clone();
    exact.sensitivity = match config.scheme {
        Scheme::LinearImplicitEuler => Sensitivity::BackwardEulerApprox,
        _ => Sensitivity::Exact,
    };
    let dynamics = mpc_dynamics(&exact)?;
    let stages = (config.reference_duration / config.dt).round() as usize;
    let gait = 2.0 * (trot::SWING_TIME + trot::DOUBLE_SUPPORT_TIME);
    let whole = |t: f64, name| {
        let k = (t / config.dt).round();
        if (k * config.dt - t).abs() > 1e-9 {
            Err(Fig7Error::Option {
                name,
                value: config.dt.to_string(),
                why: "the gait's times must be whole numbers of MPC stages",
            })
        } else {
            Ok(k as usize)
        }
    };
    let period = whole(gait, "dt")?;
    let periodic_from = whole(
        trot::STAND_TIME + REFERENCE_PERIOD_INDEX as f64 * gait,
        "dt",
    )?;
    if periodic_from + period > stages {
        return Err(Fig7Error::Option {
            name: "reference_duration",
            value: config.reference_duration.to_string(),
            why: "the optimised trot must contain the tiled gait period",
        });
    }
    let guess = trot::pd_rollout(&dynamics, stand, stages)?;
    let problem = Problem {
        dynamics,
        cost: trot::cost(stand, stages, config.dt)?,
        x0: stand.x,
        stages,
    };
    let settings = Settings {
        variant: Variant::ilqr(),
        max_iterations: config.reference_iterations,
        j_rel_min: 1e-10,
        d_max: 1e-9,
        threads: config.threads,
        ..Settings::default()
    };
    let r = Solver::new(problem, settings)?.solve(&guess)?;
    let seam = (r.x[periodic_from + period] - r.x[periodic_from]).amax();
    log::info!(
        "fig7 reference: {:?} after {} iterations, cost {:.6e}, seam {seam:.3e}",
        r.status,
        r.iterations.len() - 1,
        r.last().cost
    );
    Ok(TrotReference {
        stand: stand.clone(),
        cost: r.last().cost,
        status: r.status,
        iterations: r.iterations.len() - 1,
        x: r.x,
        u: r.u,
        periodic_from,
        period,
        seam,
    })
}

/// The controller's model: the generated HyQ dynamics over `dt` with `substeps` steps of `scheme`.
pub type MpcDynamics = Integrated<gnms_generated::hyq::HyqModel>;

/// One algorithm's closed-loop run, with everything needed for the summary and the plots.
pub struct AlgorithmRun {
    pub variant: Variant,
    pub result: SimResult,
}

/// What every algorithm's run shares: the settled stand (the plant's initial state), the offline
/// reference trot of the tracking task, and the controller state the runs start from.
pub struct Fig7Setup {
    pub stand: Stand,
    pub reference: Option<std::sync::Arc<TrotReference>>,
    pub start: InitialGuess<NX, NU>,
}

/// Settles the stand, optimises the reference (tracking task) and solves the first horizon.
pub fn setup(config: &Fig7Config) -> Result<Fig7Setup, Fig7Error> {
    validate(config)?;
    let robot = trot::robot()?;
    let stand = trot::settle(&robot, &gnms_generated::hyq::HyqModel, 1e-3, 1)?;
    let reference = match config.task {
        Fig7Task::Tracking => Some(std::sync::Arc::new(optimise_reference(config, &stand)?)),
        Fig7Task::JointReference | Fig7Task::Stand => None,
    };
    let start = initial_solution(config, &stand, reference.as_ref())?;
    Ok(Fig7Setup {
        stand,
        reference,
        start,
    })
}

fn task_cost(
    config: &Fig7Config,
    stand: &Stand,
    reference: Option<&std::sync::Arc<TrotReference>>,
) -> RecedingTrot {
    match (config.task, reference) {
        (Fig7Task::Tracking, Some(r)) => {
            let mut c =
                RecedingTrot::tracking(r.clone(), config.dt, config.stages, config.torque_weight);
            c.offer_tail = config.reference_tail;
            c
        }
        (Fig7Task::Stand, _) => RecedingTrot::standing(stand.clone(), config.dt, config.stages),
        _ => RecedingTrot::new(stand.clone(), config.dt, config.stages),
    }
}

/// The controller's discrete model.
fn mpc_dynamics(config: &Fig7Config) -> Result<MpcDynamics, Fig7Error> {
    Ok(Integrated::new(
        gnms_generated::hyq::HyqModel,
        IntegratorSettings {
            scheme: config.scheme,
            substeps: config.substeps,
            dt: config.dt,
            sensitivity: config.sensitivity,
        },
    )?)
}

/// The controller state every algorithm starts from: the first horizon's problem solved offline
/// (GNMS with the merit line search, at most [`Fig7Config::warmup_iterations`] iterations), with its
/// Riccati gains as the feedback law. The guess is the reference's first horizon for the tracking
/// task (already optimal: the solve only adds the gains), the stand's PD rollout otherwise.
pub fn initial_solution(
    config: &Fig7Config,
    stand: &Stand,
    reference: Option<&std::sync::Arc<TrotReference>>,
) -> Result<InitialGuess<NX, NU>, Fig7Error> {
    let dynamics = mpc_dynamics(config)?;
    let guess = match reference {
        Some(r) => InitialGuess {
            x: (0..=config.stages as u64).map(|j| *r.state(j)).collect(),
            u: (0..config.stages as u64).map(|j| *r.control(j)).collect(),
            feedback: None,
        },
        None => trot::pd_rollout(&dynamics, stand, config.stages)?,
    };
    let problem = Problem {
        dynamics,
        cost: task_cost(config, stand, reference),
        x0: stand.x,
        stages: config.stages,
    };
    let settings = Settings {
        variant: Variant::gnms(),
        max_iterations: config.warmup_iterations,
        threads: config.threads,
        ..Settings::default()
    };
    let res = Solver::new(problem, settings)?.solve(&guess)?;
    log::info!(
        "fig7 start: {:?} after {} iterations, cost {:.4e}",
        res.status,
        res.iterations.len() - 1,
        res.last().cost
    );
    Ok(InitialGuess {
        x: res.x,
        u: res.u,
        feedback: Some(res.feedback),
    })
}

/// Runs one algorithm in closed loop from `start`.
pub fn run_one(
    config: &Fig7Config,
    variant: Variant,
    setup: &Fig7Setup,
    plant: &PlantModel,
    bar: Option<&indicatif::ProgressBar>,
) -> Result<SimResult, Fig7Error> {
    let (stand, start) = (&setup.stand, &setup.start);
    let dynamics = mpc_dynamics(config)?;
    let cost = task_cost(config, stand, setup.reference.as_ref());
    let task = cost.clone();
    let problem = Problem {
        dynamics,
        cost,
        x0: stand.x,
        stages: config.stages,
    };
    let mut nmpc = Nmpc::new(
        problem,
        NmpcSettings {
            variant,
            iterations_per_cycle: config.iterations_per_cycle,
            step: config.step,
            threads: config.threads,
        },
    )?;
    nmpc.warm_start(start)?;
    let sim = SimConfig {
        duration: config.duration,
        dt: config.dt,
        tick: 1e-3,
        substeps: config.plant_substeps,
        fall_height: config.fall_height,
        fall_tilt: config.fall_tilt,
        clock: config.clock,
    };
    let res = simulate(&mut nmpc, plant, &task, stand.x, &sim, |ticks| {
        if let Some(b) = bar {
            b.set_position(ticks);
        }
    })?;
    Ok(res)
}

fn validate(c: &Fig7Config) -> Result<(), Fig7Error> {
    let bad = |name, value: String, why| Err(Fig7Error::Option { name, value, why });
    if !(c.duration.is_finite() && c.duration > 0.0) {
        return bad("duration", c.duration.to_string(), "must be positive");
    }
    if !(c.dt.is_finite() && c.dt >= 1e-3) || ((c.dt / 1e-3).round() * 1e-3 - c.dt).abs() > 1e-12 {
        return bad(
            "dt",
            c.dt.to_string(),
            "must be a whole number of 1 ms ticks",
        );
    }
    if c.stages < 2 {
        return bad("stages", c.stages.to_string(), "need at least 2 stages");
    }
    if c.algorithms.is_empty() {
        return bad("algorithms", String::new(), "need at least one algorithm");
    }
    if c.substeps == 0 || c.plant_substeps == 0 {
        return bad("substeps", "0".into(), "need at least one sub-step");
    }
    if !(c.torque_weight.is_finite() && c.torque_weight > 0.0) {
        return bad(
            "torque_weight",
            c.torque_weight.to_string(),
            "must be finite and positive",
        );
    }
    if !(c.mass_scale.is_finite() && c.mass_scale > 0.0) {
        return bad(
            "trunk_mass_scale",
            c.mass_scale.to_string(),
            "must be finite and positive",
        );
    }
    Ok(())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// Runs every algorithm, writes summary.json, fig7_runs.csv, fig7_trajectories.csv, fig7.svg and
/// fig7_trajectories.svg into `out`, prints a table and returns the summary.
pub fn run(config: &Fig7Config, out: &Path) -> Result<Fig7Summary, Fig7Error> {
    let setup = setup(config)?;
    let plant = PlantModel::with_trunk_mass_scale(config.mass_scale)?;
    let mut runs = Vec::new();
    let multi = indicatif::MultiProgress::new();
    if !config.progress {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let ticks = (config.duration / 1e-3).round() as u64;
    for &variant in &config.algorithms {
        let bar = multi.add(indicatif::ProgressBar::new(ticks));
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix:>14} [{bar:40}] {pos}/{len} ms simulated ({elapsed})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_prefix(variant.to_string());
        let result = run_one(config, variant, &setup, &plant, Some(&bar))?;
        bar.finish();
        runs.push(AlgorithmRun { variant, result });
    }
    let summary = summarise(config, &runs);
    write_outputs(config, &runs, &summary, out)?;
    print_table(config, &runs, &summary);
    Ok(summary)
}

/// summary.json from the runs: relative cost against the iLQR run (or the first run without one).
pub fn summarise(config: &Fig7Config, runs: &[AlgorithmRun]) -> Fig7Summary {
    let base = runs
        .iter()
        .find(|r| r.variant == Variant::ilqr())
        .or(runs.first())
        .map_or(f64::NAN, |r| r.result.accumulated_cost);
    let runs = runs
        .iter()
        .map(|r| {
            let mut c = r.result.cycle_ms.clone();
            c.sort_by(f64::total_cmp);
            let mean = c.iter().sum::<f64>() / c.len().max(1) as f64;
            Fig7Run {
                algorithm: r.variant.to_string(),
                relative_cost: r.result.accumulated_cost / base,
                mpc_hz: 1000.0 / mean,
                cycle_ms: CycleMs {
                    median: percentile(&c, 50.0),
                    p99: percentile(&c, 99.0),
                },
                threads: config.threads,
                fell: r.result.fell,
            }
        })
        .collect();
    Fig7Summary {
        experiment: "fig7",
        runs,
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Fig7Error + '_ {
    move |e| Fig7Error::Io {
        path: path.display().to_string(),
        msg: e.to_string(),
    }
}

fn write(path: &Path, text: &str) -> Result<(), Fig7Error> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(path))?;
    }
    std::fs::write(path, text).map_err(io_err(path))
}

fn write_outputs(
    config: &Fig7Config,
    runs: &[AlgorithmRun],
    summary: &Fig7Summary,
    out: &Path,
) -> Result<(), Fig7Error> {
    write(
        &out.join("summary.json"),
        &(serde_json::to_string_pretty(summary)? + "\n"),
    )?;
    let mut csv = String::from(
        "algorithm,accumulated_cost,relative_cost,simulated_s,cycles,mpc_hz,effective_hz,\
         cycle_ms_median,cycle_ms_p99,feedback_ms_median,late_cycles,threads,fell,stopped,\
         prep_rollout_ms,prep_linearise_backward_ms,\
         fb_rollout_ms,fb_linearise_backward_ms,fb_forward_ms\n",
    );
    for (r, s) in runs.iter().zip(&summary.runs) {
        let mut fb = r.result.feedback_ms.clone();
        fb.sort_by(f64::total_cmp);
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            s.algorithm,
            r.result.accumulated_cost,
            s.relative_cost,
            r.result.simulated_s,
            r.result.cycles,
            s.mpc_hz,
            r.result.cycles as f64 / r.result.simulated_s.max(1e-9),
            s.cycle_ms.median,
            s.cycle_ms.p99,
            percentile(&fb, 50.0),
            r.result.late_cycles,
            config.threads,
            s.fell,
            r.result
                .stopped
                .clone()
                .unwrap_or_default()
                .replace(',', ";"),
        );
        csv.pop();
        for v in r.result.mean_split_ms {
            csv += &format!(",{v:.3}");
        }
        csv.push('\n');
    }
    write(&out.join("fig7_runs.csv"), &csv)?;
    let mut traj = String::from("algorithm,t,trunk_z,roll,pitch");
    for leg in ["lf", "rf", "lh", "rh"] {
        for j in ["haa", "hfe", "kfe"] {
            traj += &format!(",{leg}_{j}");
        }
    }
    traj += ",lf_hfe_ref,lh_hfe_ref\n";
    for r in runs {
        for (row, rf) in r.result.trace.iter().zip(&r.result.trace_ref) {
            traj += &r.variant.to_string();
            for v in row {
                traj += &format!(",{v}");
            }
            traj += &format!(",{},{}\n", rf[1], rf[7]);
        }
    }
    write(&out.join("fig7_trajectories.csv"), &traj)?;
    plot_bars(&out.join("fig7.svg"), summary)?;
    plot_trajectories(&out.join("fig7_trajectories.svg"), runs)?;
    Ok(())
}

fn plot_err(path: &Path) -> impl Fn(String) -> Fig7Error + '_ {
    move |msg| Fig7Error::Plot {
        path: path.display().to_string(),
        msg,
    }
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Fig. 7: relative accumulated cost (left) and average NMPC frequency (right), one bar per algorithm.
fn plot_bars(path: &Path, s: &Fig7Summary) -> Result<(), Fig7Error> {
    let e = plot_err(path);
    let root = SVGBackend::new(path, (1000, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let (left, right) = root.split_horizontally(500);
    let n = s.runs.len();
    let names: Vec<String> = s.runs.iter().map(|r| r.algorithm.clone()).collect();
    let panels: [(&DrawingArea<SVGBackend, _>, &str, Vec<f64>); 2] = [
        (
            &left,
            "accumulated cost relative to iLQR",
            s.runs.iter().map(|r| r.relative_cost).collect(),
        ),
        (
            &right,
            "average NMPC frequency [Hz]",
            s.runs.iter().map(|r| r.mpc_hz).collect(),
        ),
    ];
    for (area, title, values) in panels {
        let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        let top = finite.iter().copied().fold(0.0, f64::max).max(1e-9) * 1.15;
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..n as f64, 0.0..top)
            .map_err(|x| e(x.to_string()))?;
        let labels = names.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.max(1) * 2 + 1)
            .x_label_formatter(&move |v| {
                let i = (*v - 0.5).round();
                if (v - 0.5 - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                    labels[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .draw()
            .map_err(|x| e(x.to_string()))?;
        chart
            .draw_series(values.iter().enumerate().map(|(i, &v)| {
                let v = if v.is_finite() { v } else { 0.0 };
                Rectangle::new(
                    [(i as f64 + 0.15, 0.0), (i as f64 + 0.85, v)],
                    COLOURS[i % COLOURS.len()].filled(),
                )
            }))
            .map_err(|x| e(x.to_string()))?;
        chart
            .draw_series(values.iter().enumerate().map(|(i, &v)| {
                Text::new(
                    format!("{v:.3}"),
                    (
                        i as f64 + 0.3,
                        if v.is_finite() { v } else { 0.0 } + top * 0.02,
                    ),
                    ("sans-serif", 14),
                )
            }))
            .map_err(|x| e(x.to_string()))?;
    }
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(())
}

/// Trunk height and the LF hip (HFE) joint against its reference over time, per algorithm.
fn plot_trajectories(path: &Path, runs: &[AlgorithmRun]) -> Result<(), Fig7Error> {
    let e = plot_err(path);
    let root = SVGBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let (top, bottom) = root.split_vertically(350);
    let t_end = runs
        .iter()
        .filter_map(|r| r.result.trace.last().map(|row| row[0]))
        .fold(1e-3, f64::max);
    let series = |col: usize| -> (f64, f64) {
        let v = runs
            .iter()
            .flat_map(|r| r.result.trace.iter().map(move |row| row[col]));
        let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        if lo.is_finite() && hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (0.0, 1.0)
        }
    };
    let panels = [
        (&top, "trunk height [m]", 1usize),
        (&bottom, "LF HFE [rad]", 5),
    ];
    for (area, label, col) in panels {
        let (lo, hi) = series(col);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(|x| e(x.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(label)
            .draw()
            .map_err(|x| e(x.to_string()))?;
        for (i, r) in runs.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    r.result.trace.iter().map(|row| (row[0], row[col])),
                    c.stroke_width(1),
                ))
                .map_err(|x| e(x.to_string()))?
                .label(r.variant.to_string())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c));
        }
        if col == 5 {
            if let Some(r) = runs.first() {
                chart
                    .draw_series(LineSeries::new(
                        r.result
                            .trace
                            .iter()
                            .zip(&r.result.trace_ref)
                            .map(|(row, rf)| (row[0], rf[1])),
                        BLACK.mix(0.5).stroke_width(1),
                    ))
                    .map_err(|x| e(x.to_string()))?
                    .label("reference")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|x| e(x.to_string()))?;
    }
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(())
}

fn print_table(config: &Fig7Config, runs: &[AlgorithmRun], s: &Fig7Summary) {
    println!(
        "fig7: HyQ {} NMPC, dt = {} ms, N = {}, model {:?} x{} with {:?} sensitivities, {} s simulated, {} threads, trunk mass x{}",
        match config.task {
            Fig7Task::Tracking => "trot tracking",
            Fig7Task::JointReference => "trot joint-reference",
            Fig7Task::Stand => "stand",
        },
        config.dt * 1e3,
        config.stages,
        config.scheme,
        config.substeps,
        config.sensitivity,
        config.duration,
        config.threads,
        config.mass_scale
    );
    println!(
        "{:<14} {:>10} {:>9} {:>10} {:>9} {:>6} {:>5}  stopped",
        "algorithm", "rel. cost", "MPC Hz", "median ms", "p99 ms", "late", "fell"
    );
    for (r, run) in s.runs.iter().zip(runs) {
        println!(
            "{:<14} {:>10.4} {:>9.1} {:>10.2} {:>9.2} {:>6} {:>5}  {}",
            r.algorithm,
            r.relative_cost,
            r.mpc_hz,
            r.cycle_ms.median,
            r.cycle_ms.p99,
            run.result.late_cycles,
            r.fell,
            run.result.stopped.as_deref().unwrap_or("-")
        );
    }
}
