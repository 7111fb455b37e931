//! The HyQ trot optimisation problem of the paper's Sec. IV-B, with our own cost (the paper gives no
//! numbers; the Control Toolbox ships no time-varying trot cost, ct-notes section 5).
//!
//! State (ct layout, `models/hyq.toml`): `x = [θ (0..3), p (3..6), q (6..18), ω_B (18..21), v_B (21..24),
//! q̇ (24..36)]`, legs LF, RF, LH, RH, joints HAA, HFE, KFE per leg; `u` = the 12 joint torques.
//!
//! Cost, J = Σ_n L_n + Φ(x_N) with L_n = dt/2 (|x_n - x^r_n|²_Q + |u_n - u_s|²_R),
//! Φ = 1/2 |x_N - x^r_N|²_{Q_N}, all weights diagonal:
//!
//! - Leg joint positions (the time-varying part): reference `q^r(t) = q_s + s_leg(t) (q_lift - q_s)` per
//!   leg, where `q_s` is the settled standing posture and `q_lift` flexes hip and knee (HFE +0.3 rad,
//!   KFE -0.6 rad on the front legs, mirrored on the hind legs) to lift the foot; `s_leg(t)` is a
//!   sin² bump over the leg's swing window. Diagonal pairs (LF, RH) and (RF, LH) alternate: after
//!   [`STAND_TIME`] of standing, each pair swings for [`SWING_TIME`], then both pairs stand for
//!   [`DOUBLE_SUPPORT_TIME`], then the other pair swings; the gait ends standing at the final time.
//!   Weight [`W_JOINT`].
//! - Trunk intermediate position and orientation: toward the initial (settled) pose, weights
//!   [`W_POS_XY`], [`W_POS_Z`], [`W_ORIENT`]; trunk velocities toward zero, [`W_BASE_VEL`].
//! - Joint velocities toward zero, [`W_JOINT_VEL`].
//! - Controls toward the standing torques `u_s`, [`W_TORQUE`].
//! - Final: trunk position and orientation [`WF_POSE`], joints [`WF_JOINT`] toward the standing
//!   posture, all velocities [`WF_VEL`].
//!
//! The initial guess (Sec. IV-B: "standing still in a steady state", dynamically consistent): the stand
//! posture is placed at the height where the contact springs carry the weight and settled for
//! [`SETTLE_TIME`] under a joint PD law (gains [`KP`], [`KD`], ct's `K_init`) plus the torques of
//! static equilibrium; the settled state is x_0, the settled torques u_s, and the guess is the rollout of
//! the same PD law over the horizon, which the solver is also given as the guess's feedback so that every
//! variant's first rollout reproduces it exactly (zero defects).

use gnms_codegen::rbd::{
    forward_kinematics, Data, JacobianWorkspace, Model, RbdError, Robot, RobotConfig,
    RobotWorkspace, Root,
};
use gnms_solver::{
    ContinuousModel, DiscreteDynamics, InitialGuess, Integrated, IntegratorError,
    IntegratorSettings, Problem, QuadraticTrackingCost, Scheme, Sensitivity, SolverError,
};
use nalgebra::{SMatrix, SVector};
use std::sync::Mutex;

/// States of the HyQ model.
pub const NX: usize = 36;
/// Controls (joint torques).
pub const NU: usize = 12;
/// Index of the first joint position in the state.
pub const Q: usize = 6;
/// Index of the base angular velocity.
pub const OMEGA: usize = 18;
/// Index of the first joint velocity.
pub const QD: usize = 24;

pub type State = SVector<f64, NX>;
pub type Control = SVector<f64, NU>;
pub type Gain = SMatrix<f64, NU, NX>;

/// Standing time before the first swing.
pub const STAND_TIME: f64 = 0.2;
/// Duration of one diagonal pair's swing.
pub const SWING_TIME: f64 = 0.2;
/// Both pairs on the ground between swings.
pub const DOUBLE_SUPPORT_TIME: f64 = 0.05;
/// Time spent settling the stand posture before the horizon starts.
pub const SETTLE_TIME: f64 = 3.0;
/// Joint PD gains of the initial guess's policy (ct's trot `K_init`).
pub const KP: f64 = 600.0;
pub const KD: f64 = 6.0;
/// Hip (HFE) and knee (KFE) flexion of the lift posture, front legs (hind legs mirrored).
pub const LIFT_HFE: f64 = 0.3;
pub const LIFT_KFE: f64 = -0.6;

/// Running weights (multiplied by dt).
pub const W_JOINT: f64 = 5000.0;
pub const W_JOINT_VEL: f64 = 1.0;
pub const W_POS_XY: f64 = 500.0;
pub const W_POS_Z: f64 = 2000.0;
pub const W_ORIENT: f64 = 2000.0;
pub const W_BASE_VEL: f64 = 20.0;
pub const W_TORQUE: f64 = 0.05;
/// Terminal weights.
pub const WF_POSE: f64 = 1000.0;
pub const WF_JOINT: f64 = 100.0;
pub const WF_VEL: f64 = 10.0;

/// The standing posture of ct's HyQ examples (HAA, HFE, KFE): front legs, hind legs.
pub const FRONT_STAND: [f64; 3] = [-0.2, 0.723, -1.458];
pub const HIND_STAND: [f64; 3] = [-0.2, -0.723, 1.458];

/// Height of the feet above the ground at which the four contact springs carry the robot's weight,
/// used only to place the posture before settling.
const FOOT_CLEARANCE_GUESS: f64 = 0.012;

/// What can go wrong setting up the trot problem.
#[derive(Debug, thiserror::Error)]
pub enum TrotError {
    #[error("HyQ model: {0}")]
    Model(#[from] RbdError),
    #[error("solver: {0}")]
    Solver(#[from] SolverError),
    #[error("integrator: {0}")]
    Integrator(#[from] IntegratorError),
    #[error("bad trot setting {name} = {value}: {why}")]
    Setting {
        name: &'static str,
        value: String,
        why: &'static str,
    },
    #[error("the initial guess's rollout left the finite numbers at stage {0}")]
    NonFiniteGuess(usize),
}

/// The HyQ robot of `models/hyq.toml` (model file and URDF compiled in, so the binary does not need
/// the source tree).
pub fn robot() -> Result<Robot, TrotError> {
    let cfg = RobotConfig::from_toml_str(include_str!("../../models/hyq.toml"))?;
    let model = Model::from_urdf_str(include_str!("../../models/hyq.urdf"), Root::Floating)?;
    Ok(Robot::from_config(model, &cfg)?)
}

/// A [`ContinuousModel`] over the f64 rigid-body code of [`Robot`] (the reference route, ~0.3 ms per
/// Jacobian): for checks and for machines without the generated model. Workspaces are pooled so that
/// concurrent rollouts do not allocate after warm-up.
pub struct RobotDynamics {
    robot: Robot,
    pool: Mutex<Vec<(RobotWorkspace<f64>, JacobianWorkspace<f64>)>>,
}

impl RobotDynamics {
    pub fn new(robot: Robot) -> Self {
        Self {
            robot,
            pool: Mutex::new(Vec::new()),
        }
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    fn with_ws<R>(
        &self,
        f: impl FnOnce(&mut RobotWorkspace<f64>, &mut JacobianWorkspace<f64>) -> R,
    ) -> R {
        let taken = self.pool.lock().map(|mut p| p.pop()).unwrap_or(None);
        let (mut ws, mut jw) =
            taken.unwrap_or_else(|| (self.robot.workspace(), self.robot.jacobian_workspace()));
        let r = f(&mut ws, &mut jw);
        if let Ok(mut p) = self.pool.lock() {
            p.push((ws, jw));
        }
        r
    }
}

impl Clone for RobotDynamics {
    fn clone(&self) -> Self {
        Self::new(self.robot.clone())
    }
}

impl ContinuousModel<NX, NU> for RobotDynamics {
    /// A dimension error cannot happen with the fixed sizes; should the model fail anyway the result
    /// is NaN, which the solver reports as a non-finite rollout.
    fn f(&self, x: &State, u: &Control) -> State {
        let mut out = State::from_element(f64::NAN);
        self.with_ws(|ws, _| {
            if self
                .robot
                .eval_with(ws, x.as_slice(), u.as_slice(), out.as_mut_slice())
                .is_err()
            {
                out.fill(f64::NAN);
            }
        });
        out
    }

    fn f_jac(
        &self,
        x: &State,
        u: &Control,
        a_c: &mut SMatrix<f64, NX, NX>,
        b_c: &mut SMatrix<f64, NX, NU>,
    ) -> State {
        let mut out = State::from_element(f64::NAN);
        self.with_ws(|_, jw| {
            if self
                .robot
                .eval_jacobians_with(
                    jw,
                    x.as_slice(),
                    u.as_slice(),
                    out.as_mut_slice(),
                    a_c.as_mut_slice(),
                    b_c.as_mut_slice(),
                )
                .is_err()
            {
                out.fill(f64::NAN);
            }
        });
        out
    }

    fn positions(&self) -> usize {
        gnms_codegen::GenericModel::positions(&self.robot)
    }
}

/// Horizon, discretisation and sensitivities of a trot problem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrotConfig {
    /// Horizon in seconds (the paper: 2.5 s).
    pub duration: f64,
    /// Control interval (the paper: 1 ms).
    pub dt: f64,
    /// RK4 sub-steps per control interval.
    pub substeps: usize,
    pub sensitivity: Sensitivity,
}

impl Default for TrotConfig {
    /// The paper's setting: 2.5 s, dt = 1 ms (N = 2500), two RK4 sub-steps per interval, exact
    /// sensitivities. One RK4 step of 1 ms is stable on the optimised trot but not once the state is
    /// perturbed: the contact damper (d = 1000 N s/m on a foot of little inertia) then puts an
    /// eigenvalue beyond RK4's stability bound and the tracking rollouts of Fig. 5 end in NaN; with two
    /// sub-steps they stay finite, and agree with eight sub-steps (`tests/paper_trot.rs`).
    fn default() -> Self {
        Self {
            duration: 2.5,
            dt: 1e-3,
            substeps: 2,
            sensitivity: Sensitivity::Exact,
        }
    }
}

impl TrotConfig {
    /// N = round(duration / dt).
    pub fn stages(&self) -> usize {
        (self.duration / self.dt).round() as usize
    }

    fn integrator(&self) -> IntegratorSettings {
        IntegratorSettings {
            scheme: Scheme::Rk4,
            substeps: self.substeps,
            dt: self.dt,
            sensitivity: self.sensitivity,
        }
    }

    fn validate(&self) -> Result<(), TrotError> {
        let bad = |name, value: f64, why| TrotError::Setting {
            name,
            value: value.to_string(),
            why,
        };
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(bad("dt", self.dt, "must be finite and positive"));
        }
        if !(self.duration.is_finite() && self.duration >= self.dt) {
            return Err(bad("duration", self.duration, "must be at least dt"));
        }
        Ok(())
    }
}

/// The steady standing state and its torques, and the PD law that holds it.
#[derive(Debug, Clone)]
pub struct Stand {
    pub x: State,
    pub u: Control,
    /// u = u_s + K (x - x_s): joint PD in state coordinates.
    pub gain: Gain,
}

/// The PD gain matrix of [`KP`], [`KD`] in state coordinates (u_k on joint k).
pub fn pd_gain() -> Gain {
    let mut k = Gain::zeros();
    for j in 0..NU {
        k[(j, Q + j)] = -KP;
        k[(j, QD + j)] = -KD;
    }
    k
}

fn stand_posture() -> [f64; 12] {
    let mut q = [0.0; 12];
    for leg in 0..4 {
        let src = if leg < 2 { FRONT_STAND } else { HIND_STAND };
        q[3 * leg..3 * leg + 3].copy_from_slice(&src);
    }
    q
}

/// One RK4 step of `dt` with `substeps` sub-steps under the law u = u_s + K (x - x_s).
fn pd_step<M: ContinuousModel<NX, NU>>(
    model: &M,
    x: &State,
    stand: &Stand,
    dt: f64,
    substeps: usize,
) -> (State, Control) {
    let u = stand.u + stand.gain * (x - stand.x);
    let h = dt / substeps as f64;
    let mut x = *x;
    for _ in 0..substeps {
        let k1 = model.f(&x, &u);
        let k2 = model.f(&(x + k1 * (0.5 * h)), &u);
        let k3 = model.f(&(x + k2 * (0.5 * h)), &u);
        let k4 = model.f(&(x + k3 * h), &u);
        x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
    }
    (x, u)
}

/// Places the stand posture at the spring-equilibrium height and settles it for [`SETTLE_TIME`] under
/// the PD law plus the static torques, then returns the settled state and torques.
pub fn settle<M: ContinuousModel<NX, NU>>(
    robot: &Robot,
    model: &M,
    dt: f64,
    substeps: usize,
) -> Result<Stand, TrotError> {
    let q = stand_posture();
    let mut x = State::zeros();
    x.fixed_rows_mut::<12>(Q).copy_from_slice(&q);
    // Foot height with the trunk at z = 0, to put the feet just above the ground.
    let lowest = foot_positions(robot, &x)?
        .iter()
        .map(|p| p[2])
        .fold(f64::INFINITY, f64::min);
    x[5] = FOOT_CLEARANCE_GUESS - lowest;
    // Static torques: the joint part of inverse dynamics at rest (contact forces included).
    let mut ws = robot.workspace::<f64>();
    let nv = robot.model.nv();
    let mut id = vec![0.0; nv];
    robot.inverse_dynamics_with(&mut ws, x.as_slice(), &vec![0.0; nv], &mut id)?;
    let u0 = Control::from_iterator((0..NU).map(|k| id[robot.control_index_in_state(k)]));
    let mut stand = Stand {
        x,
        u: u0,
        gain: pd_gain(),
    };
    let steps = (SETTLE_TIME / dt).round() as usize;
    let mut xk = x;
    for n in 0..steps {
        let (xn, _) = pd_step(model, &xk, &stand, dt, substeps);
        if !xn.iter().all(|v| v.is_finite()) {
            return Err(TrotError::NonFiniteGuess(n));
        }
        xk = xn;
    }
    // Re-centre the same law on the settled state: u_s is the torque it applies there.
    stand.u = u0 + stand.gain * (xk - x);
    stand.x = xk;
    Ok(stand)
}

/// World positions of the four feet (LF, RF, LH, RH).
pub fn foot_positions(robot: &Robot, x: &State) -> Result<[[f64; 3]; 4], RbdError> {
    let frames = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"];
    let pts = frame_positions(robot, x, &frames)?;
    Ok([pts[0], pts[1], pts[2], pts[3]])
}

/// World positions of named frames in state `x` (forward kinematics in f64).
pub fn frame_positions(
    robot: &Robot,
    x: &State,
    frames: &[&str],
) -> Result<Vec<[f64; 3]>, RbdError> {
    let (q, v) = robot.state_to_pinocchio(x.as_slice())?;
    let mut data = Data::<f64>::new(&robot.model);
    forward_kinematics(&robot.model, &mut data, &q, &v)?;
    frames
        .iter()
        .map(|name| {
            let id = robot.model.frame_id(name)?;
            Ok(data.frame_position(&robot.model, id))
        })
        .collect()
}

/// Swing activation of each leg (LF, RF, LH, RH) at time t in [0, 1]: a sin² bump over the leg's
/// swing windows, pair A = (LF, RH) first, then pair B = (RF, LH), alternating until the last swing
/// that ends before `duration - STAND_TIME`.
pub fn swing_activation(t: f64, duration: f64) -> [f64; 4] {
    let period = 2.0 * (SWING_TIME + DOUBLE_SUPPORT_TIME);
    let mut s = [0.0; 4];
    let tau = t - STAND_TIME;
    if tau < 0.0 || t > duration - STAND_TIME {
        return s;
    }
    let cycle = (tau / period).floor();
    let in_cycle = tau - cycle * period;
    // Swings must end before the final standing phase.
    let (pair_a, offset) = if in_cycle < SWING_TIME + DOUBLE_SUPPORT_TIME {
        (true, in_cycle)
    } else {
        (false, in_cycle - SWING_TIME - DOUBLE_SUPPORT_TIME)
    };
    let swing_start = t - offset;
    if offset < SWING_TIME && swing_start + SWING_TIME <= duration - STAND_TIME + 1e-12 {
        let b = (std::f64::consts::PI * offset / SWING_TIME).sin().powi(2);
        let legs = if pair_a { [0, 3] } else { [1, 2] };
        for l in legs {
            s[l] = b;
        }
    }
    s
}

/// The leg joint reference at time t: stand posture plus each leg's activation times its lift.
pub fn joint_reference(stand_q: &[f64], t: f64, duration: f64) -> [f64; 12] {
    let s = swing_activation(t, duration);
    let mut q = [0.0; 12];
    for leg in 0..4 {
        let sign = if leg < 2 { 1.0 } else { -1.0 };
        q[3 * leg] = stand_q[3 * leg];
        q[3 * leg + 1] = stand_q[3 * leg + 1] + s[leg] * sign * LIFT_HFE;
        q[3 * leg + 2] = stand_q[3 * leg + 2] + s[leg] * sign * LIFT_KFE;
    }
    q
}

/// The running weights (diagonal of Q, not yet times dt) and the final weights (diagonal of Q_N)
/// of the module documentation; Fig. 7's tracking cost uses them too.
pub fn weights() -> (State, State) {
    let mut q = State::zeros();
    for i in 0..3 {
        q[i] = W_ORIENT;
    }
    q[3] = W_POS_XY;
    q[4] = W_POS_XY;
    q[5] = W_POS_Z;
    for i in 0..12 {
        q[Q + i] = W_JOINT;
        q[QD + i] = W_JOINT_VEL;
    }
    for i in OMEGA..QD {
        q[i] = W_BASE_VEL;
    }
    let mut qf = State::zeros();
    for i in 0..6 {
        qf[i] = WF_POSE;
    }
    for i in 0..12 {
        qf[Q + i] = WF_JOINT;
    }
    for i in OMEGA..NX {
        qf[i] = WF_VEL;
    }
    (q, qf)
}

/// The trot cost of the module documentation around the settled stand.
pub fn cost(
    stand: &Stand,
    stages: usize,
    dt: f64,
) -> Result<QuadraticTrackingCost<NX, NU>, TrotError> {
    let duration = stages as f64 * dt;
    let (qdiag, qf) = weights();
    let q_run = SMatrix::<f64, NX, NX>::from_diagonal(&(qdiag * dt));
    let r_run = SMatrix::<f64, NU, NU>::identity() * (W_TORQUE * dt);
    let stand_q: Vec<f64> = stand.x.fixed_rows::<12>(Q).iter().copied().collect();
    let mut x_ref = Vec::with_capacity(stages + 1);
    for n in 0..=stages {
        let mut xr = stand.x;
        xr.fixed_rows_mut::<12>(Q).copy_from_slice(&joint_reference(
            &stand_q,
            n as f64 * dt,
            duration,
        ));
        for i in OMEGA..NX {
            xr[i] = 0.0;
        }
        x_ref.push(xr);
    }
    // The last reference is the terminal target: the stand pose (the gait ends standing).
    let mut xf = stand.x;
    for i in OMEGA..NX {
        xf[i] = 0.0;
    }
    if let Some(last) = x_ref.last_mut() {
        *last = xf;
    }
    Ok(QuadraticTrackingCost::new(
        x_ref,
        vec![stand.u; stages],
        vec![q_run; stages],
        vec![r_run; stages],
        SMatrix::from_diagonal(&qf),
    )?)
}

/// The discrete trot problem over a continuous model `M`.
pub type TrotProblem<M> = Problem<Integrated<M>, QuadraticTrackingCost<NX, NU>, NX, NU>;

/// The trot problem, its initial guess and the stand it starts from.
pub struct Trot<M> {
    pub problem: TrotProblem<M>,
    pub guess: InitialGuess<NX, NU>,
    pub stand: Stand,
    pub config: TrotConfig,
}

/// Builds the trot problem on `model` (generated HyQ or [`RobotDynamics`]); `robot` provides the
/// kinematics and inverse dynamics for the stand.
pub fn trot<M: ContinuousModel<NX, NU>>(
    robot: &Robot,
    model: M,
    config: TrotConfig,
) -> Result<Trot<M>, TrotError> {
    config.validate()?;
    let stand = settle(robot, &model, config.dt, config.substeps)?;
    let stages = config.stages();
    let cost = cost(&stand, stages, config.dt)?;
    let dynamics = Integrated::new(model, config.integrator())?;
    let guess = pd_rollout(&dynamics, &stand, stages)?;
    Ok(Trot {
        problem: Problem {
            dynamics,
            cost,
            x0: stand.x,
            stages,
        },
        guess,
        stand,
        config,
    })
}

/// The rollout of the stand's PD law through the discrete dynamics: the dynamically consistent initial
/// guess, with the law as its feedback.
pub fn pd_rollout<D: DiscreteDynamics<NX, NU>>(
    dynamics: &D,
    stand: &Stand,
    stages: usize,
) -> Result<InitialGuess<NX, NU>, TrotError> {
    let mut x = Vec::with_capacity(stages + 1);
    let mut u = Vec::with_capacity(stages);
    x.push(stand.x);
    for n in 0..stages {
        let un = stand.u + stand.gain * (x[n] - stand.x);
        let xn = dynamics.step(n, &x[n], &un);
        if !xn.iter().all(|v| v.is_finite()) {
            return Err(TrotError::NonFiniteGuess(n));
        }
        u.push(un);
        x.push(xn);
    }
    // The guess's own feedback: u_j + K (x_j - x_j^guess) with K the PD law reproduces the rollout.
    Ok(InitialGuess {
        x,
        u,
        feedback: Some(vec![stand.gain; stages]),
    })
}
