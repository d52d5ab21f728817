//! The robot as data: the asset schema (`assets/anymal.ron`), its validation,
//! and (in `build`) its construction in a rapier world.

pub(crate) mod build;

pub(crate) use build::{Robot, RobotBuilder, LEG_NAMES, ROBOT_GROUP, TERRAIN_GROUP};

use crate::ronfile::{self, DataError, Parsed};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A 3-vector as written in the asset file, `(x, y, z)` (x forward, y left, z up).
pub(crate) type V3 = (f32, f32, f32);

/// The embedded default robot, so the binary runs without the assets folder.
pub(crate) const DEFAULT_ASSET: &str = include_str!("../../assets/anymal.ron");

/// The robot asset (`assets/anymal.ron`): bodies, collision shapes, joints,
/// reset pose and PD control settings. Units: m, kg, kg m^2, rad, N m, rad/s.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(rename = "Robot")]
pub struct RobotAsset {
    /// Label of the robot (e.g. `"anymal-b-class"`); informational only.
    pub(crate) name: String,
    /// The trunk: its mass properties and collision box.
    pub(crate) base: Base,
    /// One leg, written for the left-front (LF) leg; the others mirror it (see `legs`).
    pub(crate) leg: Leg,
    /// The four legs in order LF, RF, LH, RH: mirror signs and standing angles.
    pub(crate) legs: Vec<LegPlacement>,
    /// Height of the base origin above the ground at reset.
    pub(crate) base_height: f32,
    /// Joint PD gains: tau = kp (target - q) - kd qd, clamped at `torque_limit`.
    pub(crate) pd: Pd,
    /// |tau| is clamped to this (N m).
    pub(crate) torque_limit: f32,
    /// Documented joint speed limit (rad/s); not enforced by the physics (RaiSim's example does not either).
    pub(crate) velocity_limit: f32,
    /// PD target = standing angle + action_scale * action.
    pub(crate) action_scale: f32,
    /// Friction coefficient of every robot collider.
    pub friction: f32,
    /// Restitution (bounciness) of every robot collider; 0 means no bounce.
    pub(crate) restitution: f32,
}

/// The robot's trunk (base body).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Base {
    /// Mass (kg).
    pub(crate) mass: f32,
    /// Centre of mass in the base frame (m).
    pub(crate) com: V3,
    /// Principal moments of inertia about the centre of mass (kg m^2).
    pub(crate) inertia: V3,
    /// Half sizes of the base collision box (m).
    pub(crate) box_half_extents: V3,
    /// Centre of the collision box in the base frame (m).
    pub(crate) box_offset: V3,
}

/// One leg link (hip, thigh or shank) and the revolute joint that moves it.
/// The body frame sits at that joint.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Link {
    /// Position of this link's joint in the parent link's frame.
    pub(crate) joint_offset: V3,
    /// Joint axis, a unit vector in the link frame (equal to the parent's at zero angle).
    pub(crate) axis: V3,
    /// Mass (kg).
    pub(crate) mass: f32,
    /// Centre of mass in the link frame (m).
    pub(crate) com: V3,
    /// Principal moments about the centre of mass, axes aligned with the link frame.
    pub(crate) inertia: V3,
}

/// A collision cylinder along the link's local y axis.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Cylinder {
    /// Radius (m).
    pub(crate) radius: f32,
    /// Full length along y (m).
    pub(crate) length: f32,
    /// Centre in the link frame (m).
    pub(crate) offset: V3,
}

/// One leg, as written for the left-front (LF) leg: three links and the
/// thigh and foot collision shapes.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Leg {
    /// Hip link, moved by the HAA (hip abduction/adduction) joint.
    pub(crate) hip: Link,
    /// Thigh link, moved by the HFE (hip flexion/extension) joint.
    pub(crate) thigh: Link,
    /// Shank link, moved by the KFE (knee flexion/extension) joint.
    pub(crate) shank: Link,
    /// Thigh collision cylinder; its ground contact counts as a fall.
    pub(crate) thigh_cylinder: Cylinder,
    /// Radius of the foot sphere (m).
    pub(crate) foot_radius: f32,
    /// Foot sphere centre in the shank frame (m).
    pub(crate) foot_offset: V3,
}

/// Where one leg sits: its name, mirror signs and standing pose.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LegPlacement {
    /// Leg name; must be LF, RF, LH, RH in that order.
    pub(crate) name: String,
    /// +1 for a front leg, -1 for a hind leg; multiplies every x figure of `leg`.
    pub(crate) x_sign: f32,
    /// +1 for a left leg, -1 for a right leg; multiplies every y figure of `leg`.
    pub(crate) y_sign: f32,
    /// Standing joint angles (HAA, HFE, KFE).
    pub(crate) standing: V3,
}

/// Joint PD controller gains, shared by all 12 joints.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Pd {
    /// Proportional gain (N m / rad).
    pub(crate) kp: f32,
    /// Derivative gain (N m s / rad).
    pub(crate) kd: f32,
}

impl RobotAsset {
    /// The embedded default asset.
    pub fn default_asset() -> Self {
        Self::parse(Path::new("assets/anymal.ron (embedded)"), DEFAULT_ASSET.to_string()).expect("the embedded robot asset is valid")
    }

    /// Reads and validates an asset file.
    pub fn load(file: &Path) -> Result<Self, DataError> {
        let parsed = ronfile::load::<RobotAsset>(file)?;
        validate(&parsed)?;
        Ok(parsed.value)
    }

    /// Parses and validates asset text (`file` names it in errors).
    pub(crate) fn parse(file: &Path, text: String) -> Result<Self, DataError> {
        let parsed = ronfile::parse::<RobotAsset>(file, text)?;
        validate(&parsed)?;
        Ok(parsed.value)
    }

    /// The 12 standing joint angles in leg order (LF, RF, LH, RH) x (HAA, HFE, KFE).
    pub(crate) fn standing(&self) -> [f32; 12] {
        let mut q = [0.0; 12];
        for (i, l) in self.legs.iter().enumerate() {
            q[3 * i..3 * i + 3].copy_from_slice(&[l.standing.0, l.standing.1, l.standing.2]);
        }
        q
    }

    /// Total mass in kg: the base plus four legs of hip, thigh and shank.
    pub fn total_mass(&self) -> f32 {
        let l = &self.leg;
        self.base.mass + 4.0 * (l.hip.mass + l.thigh.mass + l.shank.mass)
    }
}

fn finite3(v: V3) -> bool {
    v.0.is_finite() && v.1.is_finite() && v.2.is_finite()
}

/// Semantic checks; each error is located at the offending field.
fn validate(p: &Parsed<RobotAsset>) -> Result<(), DataError> {
    let a = &p.value;
    let positive = |path: &[&str], x: f32| -> Result<(), DataError> {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(p.error_at(path, format!("`{}` must be a positive number, got {x}", path.last().unwrap())))
        }
    };
    let inertia = |path: &[&str], i: V3| -> Result<(), DataError> {
        let ok = finite3(i) && i.0 > 0.0 && i.1 > 0.0 && i.2 > 0.0 && i.0 + i.1 >= i.2 && i.1 + i.2 >= i.0 && i.0 + i.2 >= i.1;
        if ok {
            Ok(())
        } else {
            Err(p.error_at(path, format!("inertia {i:?} is not physical (moments must be positive and obey the triangle inequality)")))
        }
    };
    positive(&["base", "mass"], a.base.mass)?;
    inertia(&["base", "inertia"], a.base.inertia)?;
    let h = a.base.box_half_extents;
    for x in [h.0, h.1, h.2] {
        positive(&["base", "box_half_extents"], x)?;
    }
    for (name, link) in [("hip", &a.leg.hip), ("thigh", &a.leg.thigh), ("shank", &a.leg.shank)] {
        positive(&["leg", name, "mass"], link.mass)?;
        inertia(&["leg", name, "inertia"], link.inertia)?;
        let (x, y, z) = link.axis;
        let n = (x * x + y * y + z * z).sqrt();
        if !finite3(link.axis) || (n - 1.0).abs() > 1e-4 {
            return Err(p.error_at(&["leg", name, "axis"], format!("joint axis {:?} must be a unit vector", link.axis)));
        }
        if !finite3(link.joint_offset) || !finite3(link.com) {
            return Err(p.error_at(&["leg", name], "offsets must be finite"));
        }
    }
    positive(&["leg", "thigh_cylinder", "radius"], a.leg.thigh_cylinder.radius)?;
    positive(&["leg", "thigh_cylinder", "length"], a.leg.thigh_cylinder.length)?;
    positive(&["leg", "foot_radius"], a.leg.foot_radius)?;
    if a.legs.len() != 4 {
        return Err(p.error_at(&["legs"], format!("a quadruped has 4 legs, the asset lists {}", a.legs.len())));
    }
    for (i, (l, want)) in a.legs.iter().zip(LEG_NAMES).enumerate() {
        if l.name != want {
            return Err(p.error_at(&["legs"], format!("leg {i} must be {want} (order LF, RF, LH, RH), got {:?}", l.name)));
        }
        let key = |k: &'static str| -> Vec<&str> {
            let mut v = vec!["legs"];
            v.extend(std::iter::repeat_n("name", i + 1));
            v.push(k);
            v
        };
        for (k, s) in [("x_sign", l.x_sign), ("y_sign", l.y_sign)] {
            if s != 1.0 && s != -1.0 {
                return Err(p.error_at(&key(k), format!("`{k}` of {} must be 1.0 or -1.0, got {s}", l.name)));
            }
        }
        if !finite3(l.standing) {
            return Err(p.error_at(&key("standing"), "standing angles must be finite"));
        }
    }
    for (i, (l, want)) in a.legs.iter().zip([(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]).enumerate() {
        if (l.x_sign, l.y_sign) != want {
            return Err(p.error_at(&["legs"], format!("leg {i} ({}) has signs ({}, {}), expected {want:?}", l.name, l.x_sign, l.y_sign)));
        }
    }
    positive(&["base_height"], a.base_height)?;
    positive(&["pd", "kp"], a.pd.kp)?;
    if !(a.pd.kd.is_finite() && a.pd.kd >= 0.0) {
        return Err(p.error_at(&["pd", "kd"], "`kd` must be >= 0"));
    }
    positive(&["torque_limit"], a.torque_limit)?;
    positive(&["velocity_limit"], a.velocity_limit)?;
    positive(&["action_scale"], a.action_scale)?;
    if !(a.friction.is_finite() && a.friction >= 0.0) {
        return Err(p.error_at(&["friction"], "`friction` must be >= 0"));
    }
    if !(0.0..=1.0).contains(&a.restitution) {
        return Err(p.error_at(&["restitution"], "`restitution` must lie in [0, 1]"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_asset_is_valid_and_weighs_what_the_notes_say() {
        let a = RobotAsset::default_asset();
        assert!((a.total_mass() - 30.4).abs() < 0.1, "{}", a.total_mass());
    }

    #[test]
    fn bad_mass_is_located() {
        let text = DEFAULT_ASSET.replace("mass: 1.63", "mass: -1.63");
        let e = RobotAsset::parse(Path::new("x.ron"), text).unwrap_err().to_string();
        assert!(e.starts_with("x.ron:"), "{e}");
        assert!(e.contains("mass") && e.contains("positive"), "{e}");
        let line: usize = e.split(':').nth(1).unwrap().parse().unwrap();
        assert_eq!(DEFAULT_ASSET.lines().nth(line - 1).unwrap().trim_start().split(':').next(), Some("mass"));
        assert!(DEFAULT_ASSET.lines().nth(line - 1).unwrap().contains("1.63"));
    }

    #[test]
    fn unknown_field_and_syntax_errors_are_located() {
        let e = RobotAsset::parse(Path::new("x.ron"), DEFAULT_ASSET.replace("base_height:", "base_heigth:")).unwrap_err().to_string();
        assert!(e.contains("base_heigth"), "{e}");
        let e = RobotAsset::parse(Path::new("x.ron"), DEFAULT_ASSET.replace("kp: 50.0,", "kp: 50.0,,")).unwrap_err();
        assert!(e.pos.is_some(), "{e}");
    }

    #[test]
    fn wrong_leg_count_and_bad_axis_are_rejected() {
        let t =
            DEFAULT_ASSET.replace("        LegPlacement(name: \"RH\", x_sign: -1.0, y_sign: -1.0, standing: (-0.03, -0.4, 0.8)),\n", "");
        assert!(RobotAsset::parse(Path::new("x.ron"), t).unwrap_err().to_string().contains("4 legs"));
        let t = DEFAULT_ASSET.replace("axis: (1.0, 0.0, 0.0)", "axis: (1.0, 1.0, 0.0)");
        assert!(RobotAsset::parse(Path::new("x.ron"), t).unwrap_err().to_string().contains("unit vector"));
    }
}
