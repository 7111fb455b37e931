//! Rigid-body dynamics from a URDF, generic over the scalar, with a soft ground contact.
//!
//! Everything numeric here is written once over `T: Scalar`, so the same code runs on `f64`, on
//! num-dual's dual numbers and on the code generator's tracer. Comparisons are made only on model
//! constants (`f64`), never on state-dependent values: a comparison on a traced value would freeze the
//! branch taken while tracing.
//!
//! # API (what the fixture tests code against)
//!
//! ```ignore
//! use gnms_codegen::rbd::{Model, Data, Root, rnea, crba, aba, forward_kinematics};
//! let model = Model::from_urdf_file("models/hyq.urdf", Root::Floating)?;   // or from_urdf_str
//! let mut data = Data::<f64>::new(&model);
//! let tau: &[f64] = rnea(&model, &mut data, &q, &v, &a)?;      // nv generalized forces
//! let m: &[f64] = crba(&model, &mut data, &q)?;                 // nv x nv, row-major, full symmetric
//! let ddq: &[f64] = aba(&model, &mut data, &q, &v, &tau)?;      // nv accelerations
//! forward_kinematics(&model, &mut data, &q, &v)?;               // then, for any frame:
//! let id = model.frame_id("lf_foot")?;                          // RbdError::UnknownFrame if absent
//! let p: [f64; 3] = data.frame_position(&model, id);            // world position of the frame origin
//! let vel: [f64; 3] = data.frame_linear_velocity(&model, id);   // world velocity of that point
//! let names: Vec<&str> = model.joint_names();                    // order of the joint coordinates
//! ```
//! The robot of a model file (state layout below), for simulation and code generation:
//! ```ignore
//! let robot = Robot::from_toml_file("models/hyq.toml")?;        // GenericModel: nx 36, nu 12
//! let mut ws = robot.workspace::<f64>();                          // allocate once
//! robot.eval_with(&mut ws, &x, &u, &mut xdot)?;                   // f(x, u), ABA, no allocation
//! robot.inverse_dynamics_with(&mut ws, &x, &acc, &mut gen_force)?; // RNEA in state coordinates
//! robot.mass_matrix_with(&mut ws, &x, &mut m)?;                   // CRBA in state coordinates
//! let mut jw = robot.jacobian_workspace::<f64>();
//! robot.eval_jacobians_with(&mut jw, &x, &u, &mut f, &mut a_c, &mut b_c)?; // RNEA route
//! let (q, v) = robot.state_to_pinocchio(&x)?;                     // for comparisons
//! ```
//! `evaluate_cases` is `gnms dynamics` without the files.
//!
//! Variants taking external forces (`rnea_with_forces`, `aba_with_forces`) accept one body-frame
//! [`Force`] per body. All functions check lengths and return `Err(RbdError::Dimension)` on mismatch;
//! none allocates after `Data::new`.
//!
//! # Conventions (Pinocchio's, so results compare one to one)
//!
//! - Configuration `q` (length `nq`) and velocity `v` (length `nv`):
//!   - fixed root: `q` = joint positions, `v` = joint velocities (`nq = nv = n`);
//!   - floating root (free flyer): `q = [base position in world (3), base orientation quaternion
//!     (x, y, z, w) (4), joint positions (n)]`, `v = [base linear velocity (3), base angular velocity
//!     (3), joint velocities (n)]`, both base velocities in the base (body) frame; the base linear
//!     velocity is that of the base frame's origin. `nq = 7 + n`, `nv = 6 + n`. Accelerations and
//!     forces (`a`, `ddq`, `tau`) use the layout of `v` (linear first, then angular). The quaternion
//!     need not be normalised (it is divided by its squared norm).
//! - `continuous` joints are revolute joints with one angle coordinate (Pinocchio would use
//!   `(cos, sin)`, nq = 2: fixtures must use `revolute` joints or convert).
//! - Joint order (`model.joint_names()`, the URDF joint names of the moving joints; the free flyer is
//!   not listed, its coordinates always come first): depth first from the root link, siblings in
//!   increasing byte order of the name of the joint leading to them. This is Pinocchio's order:
//!   urdfdom keeps joints in a `std::map` by name and Pinocchio recurses through the child links in
//!   that order (for HyQ: lf_haa, lf_hfe, lf_kfe, lh_*, rf_*, rh_*). For usual URDFs ordering by child
//!   link name gives the same.
//! - Bodies: one per moving joint (plus the floating root); links attached by fixed joints are merged
//!   into their parent body (inertia added), as Pinocchio does. Every link and every joint (fixed ones
//!   included) stays available as a named frame, so `lf_foot` (a link on a fixed joint) works.
//! - Gravity (0, 0, -9.81) in world unless the model file says otherwise.
//!
//! # State layout of [`Robot`] (the Control Toolbox layout, ct-notes section 3)
//!
//! Floating root, `n` joints, `nx = 12 + 2n` (36 for HyQ), `nu` = number of actuated joints:
//! `x = [θ (3): XYZ Euler angles, R_WB = Rx(θ0) Ry(θ1) Rz(θ2) (kindr's EulerAnglesXyz);
//!       p (3): base position in world; q_j (n); ω_B (3): base angular velocity in the body frame;
//!       v_B (3): base linear velocity in the body frame; q̇_j (n)]`.
//! `ẋ = [θ̇ from ω_B (singular at cos θ1 = 0), ṗ = R_WB v_B, q̇_j, ω̇_B, v̇_B, q̈_j]`.
//! Fixed root: `x = [q_j, q̇_j]`.
//! Mapping to Pinocchio: quaternion = qx(θ0) ⊗ qy(θ1) ⊗ qz(θ2) (see [`quaternion_from_euler_xyz`]),
//! position = p; `v_pin = [v_B, ω_B, q̇_j]` (note the swap: Pinocchio puts linear first);
//! `ddq_pin = [v̇_B, ω̇_B, q̈_j]` (d/dt of the body-frame velocity components is Pinocchio's body
//! spatial acceleration). The joint order in the state is `robot.state_joint_order` in the model
//! file (default Pinocchio's order; `models/hyq.toml` may choose ct's LF, RF, LH, RH).
//!
//! # Model file (TOML), see `example_model.toml` beside this file
//!
//! ```toml
//! [robot]
//! urdf = "hyq.urdf"            # relative to the TOML file (required)
//! root = "floating"            # "floating" | "fixed" (default "fixed")
//! gravity = [0.0, 0.0, -9.81]  # default
//! state_joint_order = [...]    # joint names, a permutation of all moving joints (default Pinocchio's)
//! snap_rotations = 1e-9        # optional: round placement rotation entries near 0, ±1 (fewer ops)
//! [actuation]
//! joints = [...]               # joints driven by u, in u's order (default: all, in state order)
//! [contact]                    # optional section
//! frames = ["lf_foot", ...]    # frames touching the ground z = 0
//! k = 5000.0                   # spring
//! d = 1000.0                   # damper
//! alpha = 100.0                # damper smoothing sharpness
//! alpha_n = 100.0              # > 0: exponential spring k exp(-alpha_n (z - z_offset)), else linear
//! z_offset = -0.02
//! smoothing = "sigmoid"        # "sigmoid" | "tanh" | "abs"
//! ```
//! Contact force on each frame (world coordinates, z the frame's world height, v its world velocity):
//! `F = -d v s(z)` with `s` = sigmoid `1/(1+e^{αz})`, tanh `½ tanh(-½αz) + ½` or abs
//! `½ (-αz)/(1+|αz|) + ½`; plus `F_z += k e^{-α_n (z - z_offset)}` if `α_n > 0`, else
//! `F_z += k max(z_offset - z, 0)` (written branch-free with `abs`).

//!
//! # Derivatives and code size (measured by the tests in `codegen/tests/rbd_trace.rs`)
//!
//! Traced HyQ (`models/hyq.toml`, contact on, rotations snapped at 1e-9), live operations after
//! folding: f alone 5.2k; f + A_c + B_c by num-dual duals through ABA 57.9k; by
//! [`Robot::eval_jacobians_with`] (duals through RNEA, `M` by CRBA, LTL solves) 43.1k. Without
//! snapping: 6.6k, 71.1k and 48.6k. A world-frame RNEA was tried for the duals and recorded about
//! twice as many operations, so the body-frame passes stay.

mod algorithms;
mod batch;
mod contact;
mod linalg;
mod model;
mod robot;
mod spatial;

pub use algorithms::{
    aba, aba_from_kinematics, aba_with_forces, crba, crba_from_kinematics, forward_kinematics,
    kinematics, rnea, rnea_from_kinematics, rnea_with_forces, rotation_from_quaternion, Data,
};
pub use batch::{evaluate_cases, DynamicsInput, DynamicsOutput};
pub use contact::{ContactModel, ContactParams, Smoothing};
pub use linalg::{cholesky_in_place, cholesky_solve_in_place, ltl_in_place, ltl_solve_in_place};
pub use model::{Body, Frame, JointKind, Model, Root};
pub use robot::{
    euler_xyz_rates, quaternion_from_euler_xyz, rotation_from_euler_xyz, ActuationSection,
    JacobianWorkspace, Robot, RobotConfig, RobotSection, RobotWorkspace,
};
pub use spatial::{Force, Inertia, Motion, Transform};

/// Everything that can go wrong building or evaluating a rigid-body model; each variant names the
/// offending element so a user can fix the file.
#[derive(Debug, thiserror::Error)]
pub enum RbdError {
    #[error("cannot read URDF: {0}")]
    Urdf(String),
    #[error("cannot read model file {path}: {msg}")]
    ModelFile { path: String, msg: String },
    #[error("joint '{joint}': type {kind} is not supported (use revolute, continuous, prismatic or fixed)")]
    UnsupportedJoint { joint: String, kind: String },
    #[error("joint '{joint}': {msg}")]
    BadJoint { joint: String, msg: String },
    #[error("link '{link}' has several parent joints ({joints}): closed loops are not supported")]
    MultipleParents { link: String, joints: String },
    #[error("links {links} are not reachable from the root '{root}' (closed loop or second tree)")]
    Unreachable { root: String, links: String },
    #[error("the URDF has no root link (every link is a child): closed loop")]
    NoRoot,
    #[error("the URDF has several root links: {0}")]
    SeveralRoots(String),
    #[error("link '{link}': {msg}")]
    BadInertial { link: String, msg: String },
    #[error("link '{link}' (child of moving joint '{joint}') has no inertial")]
    MissingInertial { link: String, joint: String },
    #[error("unknown frame '{0}' (not a link or joint of the URDF)")]
    UnknownFrame(String),
    #[error("unknown joint '{0}' (not a moving joint of the URDF)")]
    UnknownJoint(String),
    #[error("{what}: expected length {expected}, got {got}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("model file: {0}")]
    Config(String),
    /// Bad input values (a row of `gnms dynamics`, a joint list), named in the message.
    #[error("{0}")]
    Input(String),
}
