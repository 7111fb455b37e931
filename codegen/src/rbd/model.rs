//! The immutable kinematic tree built once from a URDF (Pinocchio's `Model`).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::spatial::{Inertia, Transform};
use super::RbdError;

/// How the URDF's root link is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Root {
    /// Welded to the world (an arm): the root link and its fixed children do not move.
    Fixed,
    /// A free-flyer joint (6 DoF) between the world and the root link (a legged robot).
    Floating,
}

/// The joint between a body and its parent.
#[derive(Clone, Debug, PartialEq)]
pub enum JointKind {
    /// Rotation about a unit axis of the joint frame (URDF revolute and continuous).
    Revolute { axis: [f64; 3] },
    /// Translation along a unit axis of the joint frame.
    Prismatic { axis: [f64; 3] },
    /// The floating root: position and orientation of the root link in world.
    FreeFlyer,
}

/// A moving body: one per moving joint (fixed children merged in), plus the floating root.
#[derive(Clone, Debug)]
pub struct Body {
    /// The URDF link carried by the joint.
    pub link: String,
    /// The URDF joint (`"root_joint"` for the free flyer, as Pinocchio names it).
    pub joint: String,
    /// Parent body; `None` is the world.
    pub parent: Option<usize>,
    pub kind: JointKind,
    /// The joint frame at zero joint position, seen from the parent body frame (`parentMjoint`).
    /// The body frame is the joint frame moved by the joint.
    pub placement: Transform<f64>,
    /// Spatial inertia in the body frame, including the merged fixed children.
    pub inertia: Inertia<f64>,
    /// First index of the joint's coordinates in `q` and in `v`.
    pub idx_q: usize,
    pub idx_v: usize,
}

/// A named frame rigidly attached to a body (or to the world): every URDF link and joint.
#[derive(Clone, Debug)]
pub struct Frame {
    pub name: String,
    /// `None` for frames fixed to the world (the root link of a fixed-base robot and its fixed
    /// children).
    pub body: Option<usize>,
    /// Frame placement in the body frame (`bodyMframe`).
    pub placement: Transform<f64>,
}

/// The kinematic tree: bodies in depth-first order (a parent comes before its children), frames,
/// gravity. Immutable after construction; workspaces live in [`super::Data`].
#[derive(Clone, Debug)]
pub struct Model {
    pub name: String,
    pub root: Root,
    pub gravity: [f64; 3],
    pub bodies: Vec<Body>,
    pub frames: Vec<Frame>,
    nq: usize,
    nv: usize,
    /// Body of each one-degree-of-freedom joint, in joint order.
    joint_bodies: Vec<usize>,
}

const GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

impl Model {
    /// Reads a URDF file; `root` chooses a fixed or floating root link.
    pub fn from_urdf_file(path: impl AsRef<Path>, root: Root) -> Result<Self, RbdError> {
        let path = path.as_ref();
        let robot = urdf_rs::read_file(path)
            .map_err(|e| RbdError::Urdf(format!("{}: {e}", path.display())))?;
        Self::from_urdf_robot(&robot, root)
    }

    /// Parses URDF text.
    pub fn from_urdf_str(text: &str, root: Root) -> Result<Self, RbdError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| RbdError::Urdf(e.to_string()))?;
        Self::from_urdf_robot(&robot, root)
    }

    pub fn nq(&self) -> usize {
        self.nq
    }
    pub fn nv(&self) -> usize {
        self.nv
    }
    /// Number of one-degree-of-freedom joints (the free flyer excluded).
    pub fn n_joints(&self) -> usize {
        self.joint_bodies.len()
    }
    pub fn is_floating(&self) -> bool {
        self.root == Root::Floating
    }
    /// Names of the moving URDF joints in the order of their coordinates (see the module doc).
    pub fn joint_names(&self) -> Vec<&str> {
        self.joint_bodies
            .iter()
            .map(|&b| self.bodies[b].joint.as_str())
            .collect()
    }
    /// Index (in joint order) of the named moving joint.
    pub fn joint_index(&self, name: &str) -> Result<usize, RbdError> {
        self.joint_bodies
            .iter()
            .position(|&b| self.bodies[b].joint == name)
            .ok_or_else(|| RbdError::UnknownJoint(name.to_string()))
    }
    /// Body of the `k`-th one-degree-of-freedom joint.
    pub fn joint_body(&self, k: usize) -> usize {
        self.joint_bodies[k]
    }
    pub fn frame_id(&self, name: &str) -> Result<usize, RbdError> {
        self.frames
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| RbdError::UnknownFrame(name.to_string()))
    }
    /// Total mass of the moving bodies.
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.inertia.mass).sum()
    }

    /// Replaces the gravity vector (world frame).
    pub fn with_gravity(mut self, g: [f64; 3]) -> Self {
        self.gravity = g;
        self
    }

    /// Rounds the entries of every joint placement rotation that lie within `tol` of 0 or ±1 to
    /// exactly that value. URDFs write quarter turns as `1.57079632679`, whose cosine is 5e-12,
    /// not 0: rounded, the rotations become signed permutations and the generated code loses the
    /// products by them. The dynamics change by about `tol` relative (1e-9 keeps them far inside
    /// the 1e-9 agreement with Pinocchio on `hyq.urdf`: the largest rounded entry there is 5e-12).
    pub fn with_snapped_rotations(mut self, tol: f64) -> Self {
        let snap = |x: &mut f64| {
            for target in [0.0, 1.0, -1.0] {
                if (*x - target).abs() <= tol {
                    *x = target;
                }
            }
        };
        for b in &mut self.bodies {
            b.placement.rot.iter_mut().flatten().for_each(snap);
        }
        self
    }

    fn from_urdf_robot(robot: &urdf_rs::Robot, root: Root) -> Result<Self, RbdError> {
        let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
        for l in &robot.links {
            if links.insert(l.name.as_str(), l).is_some() {
                return Err(RbdError::Urdf(format!(
                    "link '{}' is defined twice",
                    l.name
                )));
            }
            check_inertial(l)?;
        }
        // Children of each link, sorted by joint name (urdfdom's std::map order, hence Pinocchio's).
        let mut children: BTreeMap<&str, Vec<&urdf_rs::Joint>> = BTreeMap::new();
        let mut parent_of: HashMap<&str, Vec<&str>> = HashMap::new();
        let mut joint_names = std::collections::HashSet::new();
        for j in &robot.joints {
            if !joint_names.insert(j.name.as_str()) {
                return Err(RbdError::Urdf(format!(
                    "joint '{}' is defined twice",
                    j.name
                )));
            }
            match j.joint_type {
                urdf_rs::JointType::Revolute
                | urdf_rs::JointType::Continuous
                | urdf_rs::JointType::Prismatic
                | urdf_rs::JointType::Fixed => {}
                ref other => {
                    return Err(RbdError::UnsupportedJoint {
                        joint: j.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    })
                }
            }
            for (role, l) in [("parent", &j.parent.link), ("child", &j.child.link)] {
                if !links.contains_key(l.as_str()) {
                    return Err(RbdError::BadJoint {
                        joint: j.name.clone(),
                        msg: format!("{role} link '{l}' does not exist"),
                    });
                }
            }
            if j.mimic.is_some() {
                log::warn!(
                    "joint '{}': <mimic> ignored (the joint moves freely)",
                    j.name
                );
            }
            children.entry(j.parent.link.as_str()).or_default().push(j);
            parent_of
                .entry(j.child.link.as_str())
                .or_default()
                .push(j.name.as_str());
        }
        for v in children.values_mut() {
            v.sort_by(|a, b| a.name.cmp(&b.name));
        }
        let mut multi: Vec<(&str, &Vec<&str>)> = parent_of
            .iter()
            .filter(|(_, v)| v.len() > 1)
            .map(|(k, v)| (*k, v))
            .collect();
        multi.sort();
        if let Some((link, joints)) = multi.first() {
            return Err(RbdError::MultipleParents {
                link: link.to_string(),
                joints: joints.join(", "),
            });
        }
        let mut roots: Vec<&str> = robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .filter(|n| !parent_of.contains_key(n))
            .collect();
        if roots.is_empty() {
            return Err(RbdError::NoRoot);
        }
        if roots.len() > 1 {
            roots.sort();
            return Err(RbdError::SeveralRoots(roots.join(", ")));
        }
        let root_link = roots[0];

        let mut b = Builder {
            links: &links,
            children: &children,
            bodies: Vec::new(),
            frames: Vec::new(),
            visited: 0,
            n_q: 0,
            n_v: 0,
            joint_bodies: Vec::new(),
        };
        let root_body = match root {
            Root::Fixed => None,
            Root::Floating => {
                b.bodies.push(Body {
                    link: root_link.to_string(),
                    joint: "root_joint".to_string(),
                    parent: None,
                    kind: JointKind::FreeFlyer,
                    placement: Transform::identity(),
                    inertia: Inertia::zero(),
                    idx_q: 0,
                    idx_v: 0,
                });
                b.n_q = 7;
                b.n_v = 6;
                Some(0)
            }
        };
        b.visit(root_link, root_body, Transform::identity())?;
        if b.visited != robot.links.len() {
            let mut missing: Vec<&str> = robot
                .links
                .iter()
                .map(|l| l.name.as_str())
                .filter(|n| !b.frames.iter().any(|f| f.name == *n))
                .collect();
            missing.sort();
            return Err(RbdError::Unreachable {
                root: root_link.to_string(),
                links: missing.join(", "),
            });
        }
        for body in &b.bodies {
            if body.inertia.mass == 0.0 && body.kind != JointKind::FreeFlyer {
                return Err(RbdError::MissingInertial {
                    link: body.link.clone(),
                    joint: body.joint.clone(),
                });
            }
        }
        if let Some(r) = root_body {
            if b.bodies[r].inertia.mass == 0.0 {
                return Err(RbdError::MissingInertial {
                    link: b.bodies[r].link.clone(),
                    joint: "root_joint".to_string(),
                });
            }
        }
        Ok(Model {
            name: robot.name.clone(),
            root,
            gravity: GRAVITY,
            nq: b.n_q,
            nv: b.n_v,
            joint_bodies: b.joint_bodies,
            bodies: b.bodies,
            frames: b.frames,
        })
    }
}

fn check_inertial(l: &urdf_rs::Link) -> Result<(), RbdError> {
    let m = l.inertial.mass.value;
    let i = &l.inertial.inertia;
    let comps = [i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
    let bad = |msg: &str| RbdError::BadInertial {
        link: l.name.clone(),
        msg: msg.to_string(),
    };
    let o = &l.inertial.origin;
    if !m.is_finite()
        || comps.iter().any(|c| !c.is_finite())
        || o.xyz.0.iter().chain(o.rpy.0.iter()).any(|c| !c.is_finite())
    {
        return Err(bad("non-finite mass, inertia or origin"));
    }
    if m < 0.0 {
        return Err(bad("negative mass"));
    }
    if m == 0.0 && comps.iter().any(|&c| c != 0.0) {
        return Err(bad("zero mass with non-zero inertia"));
    }
    Ok(())
}

struct Builder<'a> {
    links: &'a HashMap<&'a str, &'a urdf_rs::Link>,
    children: &'a BTreeMap<&'a str, Vec<&'a urdf_rs::Joint>>,
    bodies: Vec<Body>,
    frames: Vec<Frame>,
    visited: usize,
    n_q: usize,
    n_v: usize,
    joint_bodies: Vec<usize>,
}

impl Builder<'_> {
    /// Adds `link` (at `b_m_l` in `body`'s frame) and, depth first, its subtree.
    fn visit(
        &mut self,
        link: &str,
        body: Option<usize>,
        b_m_l: Transform<f64>,
    ) -> Result<(), RbdError> {
        self.visited += 1;
        let l = self.links[link];
        if let Some(bi) = body {
            let inertial = &l.inertial;
            let in_link = Transform::from_xyz_rpy(inertial.origin.xyz.0, inertial.origin.rpy.0);
            let i = &inertial.inertia;
            let i_com = [
                [i.ixx, i.ixy, i.ixz],
                [i.ixy, i.iyy, i.iyz],
                [i.ixz, i.iyz, i.izz],
            ];
            // Inertia in the inertial frame, then in the link frame, then in the body frame.
            let local = Inertia::from_com(inertial.mass.value, [0.0; 3], i_com);
            let in_body = local.act(&b_m_l.compose(&in_link));
            self.bodies[bi].inertia = self.bodies[bi].inertia.add(&in_body);
        }
        self.frames.push(Frame {
            name: link.to_string(),
            body,
            placement: b_m_l,
        });
        let Some(kids) = self.children.get(link) else {
            return Ok(());
        };
        for j in kids {
            let origin = Transform::from_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0);
            let b_m_j = b_m_l.compose(&origin);
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    self.frames.push(Frame {
                        name: j.name.clone(),
                        body,
                        placement: b_m_j,
                    });
                    self.visit(&j.child.link, body, b_m_j)?;
                    continue;
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic {
                    axis: unit_axis(j)?,
                },
                _ => JointKind::Revolute {
                    axis: unit_axis(j)?,
                },
            };
            let index = self.bodies.len();
            self.bodies.push(Body {
                link: j.child.link.clone(),
                joint: j.name.clone(),
                parent: body,
                kind,
                placement: b_m_j,
                inertia: Inertia::zero(),
                idx_q: self.n_q,
                idx_v: self.n_v,
            });
            self.n_q += 1;
            self.n_v += 1;
            self.joint_bodies.push(index);
            self.frames.push(Frame {
                name: j.name.clone(),
                body: Some(index),
                placement: Transform::identity(),
            });
            self.visit(&j.child.link, Some(index), Transform::identity())?;
        }
        Ok(())
    }
}

fn unit_axis(j: &urdf_rs::Joint) -> Result<[f64; 3], RbdError> {
    let a = j.axis.xyz.0;
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if !n.is_finite() || n < 1e-12 {
        return Err(RbdError::BadJoint {
            joint: j.name.clone(),
            msg: format!("axis {a:?} is not a direction"),
        });
    }
    Ok([a[0] / n, a[1] / n, a[2] / n])
}
