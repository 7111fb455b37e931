//! The closed-loop simulation of Sec. IV-D: an NMPC controller ([`gnms_solver::Nmpc`]) against a plant
//! that is the same HyQ model integrated more finely, optionally with a different trunk mass.
//!
//! Time model (simulated real time on the controller's grid): measurements are taken at the MPC grid
//! times t_j = j dt. A cycle measures x(t_j) and runs the feedback phase, whose *measured* wall-clock
//! time τ_fb is the latency: the plant keeps running under the previous policy until t_j + τ_fb and
//! under the new one from then on (rounded up to the next control tick). The controller then shifts its
//! horizon by s = ceil((τ_fb + τ_prep) / dt) stages (at least 1, at most N - 1), τ_prep being the last measured preparation
//! time, prepares, and takes the next measurement at t_{j+s}. If the computation overruns (it finishes
//! after t_{j+s}), that measurement is still the state at t_{j+s} (the sensors buffer it) and the
//! feedback starts late, which adds to the latency. The plant and the controller run one after the other
//! in this process, so the controller's times are not disturbed by the plant simulation; only the
//! simulated clock couples them.
//!
//! The low-level controller runs at the control tick (1 ms):
//! `u(t) = u_ff[n] + L[n] (x(t) - x_ref(t))` with n the policy stage containing t and x_ref
//! linearly interpolated inside the stage (the state layout is Euler angles, so interpolation is
//! meaningful); the torque is held over the tick, during which the plant takes `substeps` RK4
//! steps.

use super::trot::{Control, RobotDynamics, State, TrotError, NU, NX};
use gnms_solver::{ContinuousModel, DiscreteDynamics, Nmpc, NmpcError, OwnedPolicy, RecedingCost};
use std::time::Instant;

/// The plant's dynamics: the generated HyQ model, or the f64 rigid-body code of a modified robot.
pub enum PlantModel {
    Nominal(gnms_generated::hyq::HyqModel),
    /// A robot whose trunk inertia (mass, first and second moments) is scaled: a uniformly heavier or
    /// lighter trunk with the same centre of mass.
    Mismatched(Box<RobotDynamics>),
}

impl PlantModel {
    /// The nominal plant for `mass_scale == 1`, otherwise HyQ with its trunk inertia scaled.
    pub fn with_trunk_mass_scale(mass_scale: f64) -> Result<Self, TrotError> {
        if !(mass_scale.is_finite() && mass_scale > 0.0) {
            return Err(TrotError::Setting {
                name: "mass_scale",
                value: mass_scale.to_string(),
                why: "must be finite and positive",
            });
        }
        if mass_scale == 1.0 {
            return Ok(Self::Nominal(gnms_generated::hyq::HyqModel));
        }
        let mut robot = super::trot::robot()?;
        let trunk = robot
            .model
            .bodies
            .iter_mut()
            .find(|b| b.joint == "root_joint")
            .ok_or(TrotError::Setting {
                name: "mass_scale",
                value: mass_scale.to_string(),
                why: "the model has no floating trunk",
            })?;
        let inertia = &mut trunk.inertia;
        inertia.mass *= mass_scale;
        for k in 0..3 {
            inertia.h[k] *= mass_scale;
            for l in 0..3 {
                inertia.i[k][l] *= mass_scale;
            }
        }
        Ok(Self::Mismatched(Box::new(RobotDynamics::new(robot))))
    }
}

impl ContinuousModel<NX, NU> for PlantModel {
    fn f(&self, x: &State, u: &Control) -> State {
        match self {
            Self::Nominal(m) => m.f(x, u),
            Self::Mismatched(m) => m.f(x, u),
        }
    }

    fn f_jac(
        &self,
        x: &State,
        u: &Control,
        a_c: &mut nalgebra::SMatrix<f64, NX, NX>,
        b_c: &mut nalgebra::SMatrix<f64, NX, NU>,
    ) -> State {
        match self {
            Self::Nominal(m) => m.f_jac(x, u, a_c, b_c),
            Self::Mismatched(m) => m.f_jac(x, u, a_c, b_c),
        }
    }

    fn positions(&self) -> usize {
        match self {
            Self::Nominal(m) => m.positions(),
            Self::Mismatched(m) => m.positions(),
        }
    }
}

/// How the simulated clock charges the controller's computation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Clock {
    /// The measured wall-clock times of each phase (the experiment).
    Measured,
    /// Fixed times per cycle, ms: a run independent of the machine's load, reproducible bit for bit
    /// (tests). The measured times are still recorded.
    Fixed {
        feedback_ms: f64,
        preparation_ms: f64,
    },
}

/// Settings of a closed-loop run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Simulated time in seconds.
    pub duration: f64,
    /// The controller's stage length (MPC dt).
    pub dt: f64,
    /// Low-level control tick; dt must be a whole number of ticks.
    pub tick: f64,
    /// RK4 steps of the plant per tick.
    pub substeps: usize,
    /// The robot has fallen when the trunk is lower than this (m) ...
    pub fall_height: f64,
    /// ... or rolled or pitched beyond this (rad).
    pub fall_tilt: f64,
    pub clock: Clock,
}

/// What one closed-loop run measured.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SimResult {
    /// Σ_j L_j(x(t_j), u(t_j)) over the grid times of the simulated interval: the accumulated
    /// intermediate cost.
    pub accumulated_cost: f64,
    /// Simulated seconds (less than asked when the robot fell or the controller failed).
    pub simulated_s: f64,
    pub cycles: usize,
    /// Computation time of each cycle (shift + prepare + feedback), ms.
    pub cycle_ms: Vec<f64>,
    /// Feedback-phase latency of each cycle, ms.
    pub feedback_ms: Vec<f64>,
    /// Mean over the cycles of each phase's parts, ms: preparation (rollout; sensitivities, cost
    /// models and backward sweep, overlapped) then feedback (the same two, and the forward sweep).
    pub mean_split_ms: [f64; 5],
    /// Cycles whose computation overran the next measurement time.
    pub late_cycles: usize,
    pub fell: bool,
    /// Why the run stopped early, if it did.
    pub stopped: Option<String>,
    /// Trace at every grid time: t, trunk height, roll, pitch, and the 12 joint positions.
    pub trace: Vec<[f64; 16]>,
    /// The joint reference of the cost at the same times.
    pub trace_ref: Vec<[f64; 12]>,
}

/// The running cost of the task at absolute stage j, and its joint reference, for bookkeeping.
pub trait TaskCost {
    fn running(&self, stage: u64, x: &State, u: &Control) -> f64;
    fn joint_reference(&self, stage: u64) -> [f64; 12];
}

/// One closed-loop run: `nmpc` must be warm-started (the horizon's stage 0 at t = 0) and `x0` is the
/// plant's initial state. `progress` gets the control ticks done. A controller failure during the run
/// (e.g. a non-finite rollout) does not abort it: it is recorded in [`SimResult::stopped`] and the plant
/// runs on under the last policy. Only a failure of the very first preparation is an error.
pub fn simulate<D, C, P, T>(
    nmpc: &mut Nmpc<D, C, NX, NU>,
    plant: &P,
    task: &T,
    x0: State,
    cfg: &SimConfig,
    mut progress: impl FnMut(u64),
) -> Result<SimResult, NmpcError>
where
    D: DiscreteDynamics<NX, NU>,
    C: RecedingCost<NX, NU>,
    P: ContinuousModel<NX, NU>,
    T: TaskCost,
{
    let ticks_per_stage = (cfg.dt / cfg.tick).round().max(1.0) as u64;
    let tick = cfg.dt / ticks_per_stage as f64;
    let h = tick / cfg.substeps.max(1) as f64;
    let total_ticks = (cfg.duration / tick).round() as u64;
    let mut res = SimResult::default();
    let mut x = x0;
    let mut now_tick: u64 = 0;
    // Policies: the one in force and the one waiting for its activation tick.
    let mut active = OwnedPolicy::<NX, NU>::default();
    let mut pending = OwnedPolicy::<NX, NU>::default();
    let mut pending_from: Option<u64> = None;
    // The first cycle's preparation is part of the start-up (t < 0).
    nmpc.prepare()?;
    let mut prep_ms = match cfg.clock {
        Clock::Measured => nmpc.times().preparation_ms + nmpc.times().shift_ms,
        Clock::Fixed { preparation_ms, .. } => preparation_ms,
    };
    let mut busy_until_s = 0.0_f64;
    let mut first = true;
    let mut meas_tick: u64 = 0;
    'outer: while meas_tick < total_ticks {
        // Plant up to the measurement.
        if !advance(
            plant,
            task,
            cfg,
            &mut x,
            &mut now_tick,
            meas_tick,
            ticks_per_stage,
            tick,
            h,
            &mut active,
            &mut pending,
            &mut pending_from,
            &mut res,
        ) {
            break 'outer;
        }
        let x_meas = x;
        let t_meas = meas_tick as f64 * tick;
        let start_s = t_meas.max(busy_until_s);
        let t = Instant::now();
        let policy = match nmpc.feedback(&x_meas) {
            Ok(p) => p,
            Err(e) => {
                res.stopped = Some(format!("controller: {e}"));
                break 'outer;
            }
        };
        let measured_fb_ms = t.elapsed().as_secs_f64() * 1e3;
        let fb_ms = match cfg.clock {
            Clock::Measured => measured_fb_ms,
            Clock::Fixed { feedback_ms, .. } => feedback_ms,
        };
        if first {
            active.assign(&policy);
            first = false;
        } else {
            pending.assign(&policy);
            let act_s = start_s + fb_ms * 1e-3;
            pending_from = Some((act_s / tick).ceil() as u64);
        }
        res.feedback_ms.push(measured_fb_ms);
        // Next measurement: whole stages covering the expected computation.
        let expected_s = (fb_ms + prep_ms) * 1e-3;
        // A computation longer than the whole horizon cannot shift past it: the cycle is then late.
        let s = ((expected_s / cfg.dt).ceil() as usize).clamp(1, nmpc.partition().stages() - 1);
        if let Err(e) = nmpc.shift(s).and_then(|_| nmpc.prepare()) {
            res.stopped = Some(format!("controller: {e}"));
            res.cycles += 1;
            break 'outer;
        }
        let measured_prep_ms = nmpc.times().preparation_ms + nmpc.times().shift_ms;
        prep_ms = match cfg.clock {
            Clock::Measured => measured_prep_ms,
            Clock::Fixed { preparation_ms, .. } => preparation_ms,
        };
        let (p, f) = (&nmpc.times().preparation, &nmpc.times().feedback);
        let parts = [
            p.rollout_ms,
            p.overlapped_ms,
            f.rollout_ms,
            f.overlapped_ms,
            f.forward_ms,
        ];
        for (m, v) in res.mean_split_ms.iter_mut().zip(parts) {
            *m += v;
        }
        let cycle_ms = fb_ms + prep_ms;
        res.cycle_ms.push(measured_fb_ms + measured_prep_ms);
        res.cycles += 1;
        busy_until_s = start_s + cycle_ms * 1e-3;
        meas_tick += s as u64 * ticks_per_stage;
        if busy_until_s > meas_tick as f64 * tick {
            res.late_cycles += 1;
        }
        progress(now_tick);
    }
    if !res.fell {
        // Run the plant to the end under the last policies (also after a controller failure: the
        // last policy stays in force).
        advance(
            plant,
            task,
            cfg,
            &mut x,
            &mut now_tick,
            total_ticks,
            ticks_per_stage,
            tick,
            h,
            &mut active,
            &mut pending,
            &mut pending_from,
            &mut res,
        );
    }
    res.simulated_s = now_tick as f64 * tick;
    let cycles = res.cycle_ms.len().max(1) as f64;
    res.mean_split_ms.iter_mut().for_each(|m| *m /= cycles);
    progress(now_tick);
    Ok(res)
}

/// Integrates the plant tick by tick up to `until` under the policy in force, switching to the pending
/// one at its activation tick; accumulates the cost and the trace at grid times. Returns false when the
/// robot fell or the state left the finite numbers.
#[allow(clippy::too_many_arguments)]
fn advance<P: ContinuousModel<NX, NU>, T: TaskCost>(
    plant: &P,
    task: &T,
    cfg: &SimConfig,
    x: &mut State,
    now: &mut u64,
    until: u64,
    ticks_per_stage: u64,
    tick: f64,
    h: f64,
    active: &mut OwnedPolicy<NX, NU>,
    pending: &mut OwnedPolicy<NX, NU>,
    pending_from: &mut Option<u64>,
    res: &mut SimResult,
) -> bool {
    while *now < until {
        if let Some(from) = *pending_from {
            if *now >= from {
                std::mem::swap(active, pending);
                *pending_from = None;
            }
        }
        let u = control(active, *now, ticks_per_stage, x);
        if now.is_multiple_of(ticks_per_stage) {
            let j = *now / ticks_per_stage;
            res.accumulated_cost += task.running(j, x, &u);
            let mut row = [0.0; 16];
            row[0] = *now as f64 * tick;
            row[1] = x[5];
            row[2] = x[0];
            row[3] = x[1];
            for k in 0..12 {
                row[4 + k] = x[6 + k];
            }
            res.trace.push(row);
            res.trace_ref.push(task.joint_reference(j));
        }
        for _ in 0..cfg.substeps.max(1) {
            let k1 = plant.f(x, &u);
            let k2 = plant.f(&(*x + k1 * (0.5 * h)), &u);
            let k3 = plant.f(&(*x + k2 * (0.5 * h)), &u);
            let k4 = plant.f(&(*x + k3 * h), &u);
            *x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
        }
        *now += 1;
        if !x.iter().all(|v| v.is_finite()) {
            note(
                res,
                format!("plant state not finite at t = {:.3} s", *now as f64 * tick),
            );
            res.fell = true;
            return false;
        }
        if x[5] < cfg.fall_height || x[0].abs() > cfg.fall_tilt || x[1].abs() > cfg.fall_tilt {
            res.fell = true;
            note(res, format!("fell at t = {:.3} s", *now as f64 * tick));
            return false;
        }
    }
    true
}

/// Adds `what` to the reasons the run stopped (a controller failure first, then the fall it caused).
fn note(res: &mut SimResult, what: String) {
    res.stopped = Some(match res.stopped.take() {
        Some(first) => format!("{first}; then {what}"),
        None => what,
    });
}

/// The low-level law at tick `now`: the policy's stage containing it, x_ref interpolated in the stage.
fn control(p: &OwnedPolicy<NX, NU>, now: u64, ticks_per_stage: u64, x: &State) -> Control {
    let start = p.start_stage * ticks_per_stage;
    let rel = now.saturating_sub(start);
    let n = (rel / ticks_per_stage) as usize;
    let last = p.u_ff.len() - 1;
    if n > last {
        return p.u_ff[last] + p.gain[last] * (x - p.x_ref[last + 1]);
    }
    let frac = (rel % ticks_per_stage) as f64 / ticks_per_stage as f64;
    let x_ref = p.x_ref[n] + (p.x_ref[n + 1] - p.x_ref[n]) * frac;
    p.u_ff[n] + p.gain[n] * (x - x_ref)
}
