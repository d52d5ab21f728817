//! Building the robot in a rapier world, and reading and driving its joints.
//!
//! Joints are rapier *impulse* revolute joints between free bodies, not a
//! reduced-coordinate multibody: measured on this project's machine, a
//! 13-body quadruped steps at ~24k physics steps/s with impulse joints and
//! ~4.7k with multibody joints (one thread), and the whole study needs
//! billions of physics steps. Joint angles and speeds are read back from the
//! relative pose and velocity of the two bodies; PD torques are applied by us
//! as equal and opposite body torques about the joint axis.

use super::{RobotAsset, V3};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

/// Leg names in the order used everywhere: left-front, right-front, left-hind, right-hind.
pub(crate) const LEG_NAMES: [&str; 4] = ["LF", "RF", "LH", "RH"];

/// Collision group of the robot's colliders; they never collide with each other.
pub(crate) const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the terrain.
pub(crate) const TERRAIN_GROUP: Group = Group::GROUP_2;

/// One revolute joint: which bodies, and its axis in the parent's frame
/// (equal to the axis in the child's frame, the frames being aligned at zero).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Joint {
    /// Body on the base side of the joint.
    pub(crate) parent: RigidBodyHandle,
    /// Body the joint moves (the link).
    pub(crate) child: RigidBodyHandle,
    /// Unit rotation axis in the parent's frame.
    pub(crate) axis: Vector,
    /// The parent's place in [`Robot::body_handles`] (0 for the base).
    pub(crate) parent_slot: usize,
    /// The joint's anchor in the parent's frame (the child's origin is the other anchor).
    pub(crate) anchor: Vector,
}

/// Handles of a robot built in a world.
#[derive(Clone, Debug)]
pub(crate) struct Robot {
    /// The base (trunk) body.
    pub(crate) base: RigidBodyHandle,
    /// Joints in leg order (LF, RF, LH, RH) x (HAA, HFE, KFE).
    pub(crate) joints: [Joint; 12],
    /// Colliders whose touching the ground is a fall: the base box and the thighs.
    pub(crate) fall_colliders: [ColliderHandle; 5],
    /// Foot spheres, leg order.
    pub(crate) feet: [ColliderHandle; 4],
}

fn v(t: V3) -> Vector {
    Vector::new(t.0, t.1, t.2)
}

fn mirror(t: V3, sx: f32, sy: f32) -> Vector {
    Vector::new(t.0 * sx, t.1 * sy, t.2)
}

/// Rotation by `angle` about the unit `axis`, through libm so the bits do not
/// depend on the platform's trigonometry.
pub(crate) fn axis_angle(axis: Vector, angle: f32) -> Rotation {
    let (s, c) = (libm::sinf(0.5 * angle), libm::cosf(0.5 * angle));
    Rotation::from_xyzw(axis.x * s, axis.y * s, axis.z * s, c)
}

/// Builder of a robot in a world: where its base starts, its joint angles and
/// its initial velocity.
pub(crate) struct RobotBuilder<'a> {
    asset: &'a RobotAsset,
    base_position: Vector,
    joint_angles: [f32; 12],
    base_linvel: Vector,
}

impl<'a> RobotBuilder<'a> {
    /// A robot at the origin, standing pose, at rest.
    pub(crate) fn new(asset: &'a RobotAsset) -> Self {
        Self { asset, base_position: Vector::new(0.0, 0.0, asset.base_height), joint_angles: asset.standing(), base_linvel: Vector::ZERO }
    }

    /// Where the base origin starts (world frame, m); default: above the origin at `base_height`.
    #[must_use]
    pub(crate) fn base_position(mut self, p: Vector) -> Self {
        self.base_position = p;
        self
    }

    /// Initial joint angles in leg order (rad); default: the standing pose.
    #[must_use]
    pub(crate) fn joint_angles(mut self, q: [f32; 12]) -> Self {
        self.joint_angles = q;
        self
    }

    /// Initial linear velocity of every body (a rigid translation of the robot).
    #[must_use]
    pub(crate) fn linvel(mut self, v: Vector) -> Self {
        self.base_linvel = v;
        self
    }

    /// Inserts the 13 bodies, their colliders and 12 revolute joints into the
    /// given sets, and returns their handles.
    pub(crate) fn build(self, bodies: &mut RigidBodySet, colliders: &mut ColliderSet, joints: &mut ImpulseJointSet) -> Robot {
        let a = self.asset;
        let groups = InteractionGroups::new(ROBOT_GROUP, TERRAIN_GROUP, InteractionTestMode::And);
        let dynamic = |pose: Pose, mass: f32, com: Vector, inertia: Vector| {
            RigidBodyBuilder::dynamic()
                .pose(pose)
                .linvel(self.base_linvel)
                .additional_mass_properties(MassProperties::new(com, mass, inertia))
                .can_sleep(false)
                .build()
        };
        let collider = |shape: ColliderBuilder| {
            shape
                .density(0.0) // masses come from the asset, not from the shapes
                .friction(a.friction)
                .restitution(a.restitution)
                .collision_groups(groups)
                .build()
        };

        let base_pose = Pose::from_translation(self.base_position);
        let base = bodies.insert(dynamic(base_pose, a.base.mass, v(a.base.com), v(a.base.inertia)));
        let bh = a.base.box_half_extents;
        let base_box = colliders.insert_with_parent(
            collider(ColliderBuilder::cuboid(bh.0, bh.1, bh.2).translation(v(a.base.box_offset))),
            base,
            bodies,
        );

        let mut joint_list: Vec<Joint> = Vec::with_capacity(12);
        let mut thighs = Vec::with_capacity(4);
        let mut feet = Vec::with_capacity(4);
        let leg = &a.leg;
        for (i, place) in a.legs.iter().enumerate() {
            let (sx, sy) = (place.x_sign, place.y_sign);
            let mut parent = base;
            let mut parent_pose = base_pose;
            for (j, link) in [&leg.hip, &leg.thigh, &leg.shank].into_iter().enumerate() {
                let offset = mirror(link.joint_offset, sx, sy);
                let axis = v(link.axis);
                let angle = self.joint_angles[3 * i + j];
                let pose = Pose::from_parts(parent_pose.transform_point(offset), parent_pose.rotation * axis_angle(axis, angle));
                let body = bodies.insert(dynamic(pose, link.mass, mirror(link.com, sx, sy), v(link.inertia)));
                let joint = RevoluteJointBuilder::new(axis).local_anchor1(offset).local_anchor2(Vector::ZERO);
                joints.insert(parent, body, joint, true);
                // Body slots: the base is 0, joint k's child is k + 1.
                let parent_slot = if parent == base { 0 } else { joint_list.len() };
                joint_list.push(Joint { parent, child: body, axis, parent_slot, anchor: offset });
                match j {
                    1 => {
                        let c = &leg.thigh_cylinder;
                        // rapier's cylinder runs along its local y axis, as the thigh's does.
                        let shape = ColliderBuilder::cylinder(0.5 * c.length, c.radius).translation(mirror(c.offset, sx, sy));
                        thighs.push(colliders.insert_with_parent(collider(shape), body, bodies));
                    }
                    2 => {
                        let shape = ColliderBuilder::ball(leg.foot_radius).translation(mirror(leg.foot_offset, sx, sy));
                        feet.push(colliders.insert_with_parent(collider(shape), body, bodies));
                    }
                    _ => {}
                }
                parent = body;
                parent_pose = pose;
            }
        }
        Robot {
            base,
            joints: joint_list.try_into().unwrap(),
            fall_colliders: [base_box, thighs[0], thighs[1], thighs[2], thighs[3]],
            feet: feet.try_into().unwrap(),
        }
    }
}

impl Robot {
    /// Joint angles and speeds, leg order.
    pub(crate) fn joint_state(&self, bodies: &RigidBodySet) -> ([f32; 12], [f32; 12]) {
        let mut q = [0.0; 12];
        let mut qd = [0.0; 12];
        for (k, jt) in self.joints.iter().enumerate() {
            let p = &bodies[jt.parent];
            let c = &bodies[jt.child];
            let rel = p.rotation().inverse() * *c.rotation();
            // The relative rotation is about the joint axis (up to the joint's
            // constraint error); its angle is 2 atan2(<xyz, axis>, w).
            let s = rel.x * jt.axis.x + rel.y * jt.axis.y + rel.z * jt.axis.z;
            let mut angle = 2.0 * libm::atan2f(s, rel.w);
            if angle > core::f32::consts::PI {
                angle -= 2.0 * core::f32::consts::PI;
            } else if angle < -core::f32::consts::PI {
                angle += 2.0 * core::f32::consts::PI;
            }
            q[k] = angle;
            let axis_world = *p.rotation() * jt.axis;
            qd[k] = (c.angvel() - p.angvel()).dot(axis_world);
        }
        (q, qd)
    }

    /// Applies joint torques for the next physics step (replacing any earlier ones).
    ///
    /// Each body's torque is summed here exactly as rapier's `reset_torques`
    /// then `add_torque` would sum it (same order, zero vectors skipped, a
    /// torque equal to zero kept as it is), and written with the vendored
    /// `set_user_torque_untracked`: reaching the bodies mutably instead
    /// would put them in rapier's modified set, which regenerates the joint
    /// solver's colouring and builders at every physics step.
    pub(crate) fn set_torques(&self, bodies: &mut RigidBodySet, tau: &[f32; 12]) {
        let mut sums = [Vector::ZERO; 13];
        for (sum, b) in sums.iter_mut().zip(self.body_handles()) {
            let old = bodies[b].user_torque();
            // `reset_torques` leaves a torque that compares equal to zero (a -0.0) as it is.
            *sum = if old != Vector::ZERO { Vector::ZERO } else { old };
        }
        let add = |sum: &mut Vector, t: Vector| {
            if t != Vector::ZERO {
                *sum += t;
            }
        };
        for (k, (jt, &t)) in self.joints.iter().zip(tau).enumerate() {
            let axis_world = *bodies[jt.parent].rotation() * jt.axis;
            add(&mut sums[k + 1], axis_world * t);
            add(&mut sums[jt.parent_slot], axis_world * -t);
        }
        for (sum, b) in sums.into_iter().zip(self.body_handles()) {
            bodies.set_user_torque_untracked(b, sum);
        }
    }

    /// The 13 bodies: base, then each joint's child.
    pub(crate) fn body_handles(&self) -> impl Iterator<Item = RigidBodyHandle> + '_ {
        std::iter::once(self.base).chain(self.joints.iter().map(|j| j.child))
    }
}
