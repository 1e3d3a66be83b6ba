//! The UR5 with the suction cup on its flange: the approach of a grasp — pre-grasp
//! above the point, along the normal, then just past the surface — solved by analytic IK at every
//! waypoint (nearest solution within the joint limits), with the link capsules and the cup
//! checked against the basket and the table.

pub mod collision;
pub mod kinematics;

use crate::config::ArmConfig;
use collision::{Capsule, StaticBox};
use kinematics::{Joints, Transform};
use rapier3d::math::Vec3;

/// Link capsule radii (upper arm, forearm, the three wrist links), metres (UR5 tube sizes).
const LINK_RADII: [f32; 5] = [0.06, 0.045, 0.04, 0.04, 0.04];
/// Length of the compliant cup bellows that is not checked for contact, metres.
const BELLOWS_M: f32 = 0.02;

/// Result of planning one approach.
#[derive(Debug, Clone, PartialEq)]
pub enum Approach {
    /// Every waypoint solved and clear; the joints at contact.
    Clear(Joints),
    /// No IK solution within the limits at some waypoint.
    IkFailure,
    /// A link or the cup touches the basket or the table.
    Collision,
}

/// The arm: its base, tool, limits and the static world it must not touch.
#[derive(Debug, Clone)]
pub struct Arm {
    config: ArmConfig,
    cup_radius: f32,
    obstacles: Vec<StaticBox>,
    /// Each obstacle's world-frame bounds: a capsule outside them is not checked further.
    obstacle_bounds: Vec<(Vec3, Vec3)>,
    /// Joints of the home pose (above the basket centre, cup down).
    pub home: Joints,
}

impl Arm {
    /// An arm for `config`; `obstacles` are the basket and table boxes; `home_point` is where the
    /// cup points down at rest.
    pub fn new(
        config: &ArmConfig,
        cup_radius: f32,
        obstacles: Vec<StaticBox>,
        home_point: Vec3,
    ) -> Self {
        let obstacle_bounds = obstacles.iter().map(StaticBox::world_bounds).collect();
        let mut arm =
            Self { config: config.clone(), cup_radius, obstacles, obstacle_bounds, home: [0.0; 6] };
        let reference = [0.0, -1.2, 1.6, -1.97, -1.57, 0.0];
        arm.home = arm.solve(home_point, Vec3::Z, &reference).unwrap_or(reference);
        arm
    }

    /// The flange pose in the base frame for a cup face at `point` whose axis points along
    /// `-normal`.
    pub fn flange_pose(&self, point: Vec3, normal: Vec3) -> Transform {
        let z = (-normal).normalize().as_dvec3();
        let reference =
            if z.x.abs() < 0.9 { rapier3d::glamx::DVec3::X } else { rapier3d::glamx::DVec3::Y };
        let x = (reference - z * reference.dot(z)).normalize();
        let y = z.cross(x);
        let base = Vec3::from(self.config.base_m).as_dvec3();
        let flange = point.as_dvec3() - z * f64::from(self.config.tool_length_m) - base;
        [
            [x.x, y.x, z.x, flange.x],
            [x.y, y.y, z.y, flange.y],
            [x.z, y.z, z.z, flange.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// IK for the cup face at `point` with the cup axis along `-normal`, nearest `reference`.
    pub fn solve(&self, point: Vec3, normal: Vec3, reference: &Joints) -> Option<Joints> {
        self.solve_with_frames(point, normal, reference).map(|(q, _)| q)
    }

    /// [`Self::solve`], and the solution's joint frames (those its check computed; what
    /// [`kinematics::frames`] gives for it, from the same sines and cosines).
    ///
    /// The answer is the closed form's candidate nearest `reference` (ties: the first in the
    /// closed form's order) among those within the limits whose forward kinematics reproduce the
    /// pose. Joints 1, 5 and 6 of a wrist branch bound the distance of both its candidates from
    /// below, so the branches are solved nearest bound first and a branch whose bound is past a
    /// reproducing candidate is never solved: the same answer as checking every candidate
    /// (tested against that), with most of the closed form's arctangents left out.
    fn solve_with_frames(
        &self,
        point: Vec3,
        normal: Vec3,
        reference: &Joints,
    ) -> Option<(Joints, [Transform; 7])> {
        let pose = self.flange_pose(point, normal);
        let min = self.config.joint_min.map(f64::from);
        let max = self.config.joint_max.map(f64::from);
        let branches = kinematics::branches(&pose, reference[5]);
        let branches = branches.as_slice();
        // (bound, branch) of the branches whose three joints fit the limits, nearest first.
        let mut order = [(0.0f64, 0usize); 4];
        let mut len = 0;
        'branches: for (b, branch) in branches.iter().enumerate() {
            let mut bound = 0.0;
            for (j, q) in branch.fixed_joints() {
                match kinematics::joint_within_limits(q, reference[j], min[j], max[j]) {
                    Some(placed) => bound += (placed - reference[j]).abs(),
                    None => continue 'branches,
                }
            }
            order[len] = (bound, b);
            len += 1;
        }
        let order = &mut order[..len];
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // Candidates solved so far: (distance, position in the closed form, joints, sines and
        // cosines); `None` once checked and found not to reproduce the pose.
        let mut solved: [Option<(f64, usize, Joints, kinematics::SinCos)>; 8] = [None; 8];
        let mut count = 0;
        let mut next = 0;
        loop {
            let nearest = solved[..count]
                .iter()
                .enumerate()
                .filter_map(|(k, c)| c.map(|c| (k, c)))
                .min_by(|(_, a), (_, b)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            // A margin far above the sums' rounding: a candidate nearer than it is nearer than
            // every candidate of the branches not yet solved.
            let unsolved_bound = order.get(next).map(|o| o.0 * (1.0 - 1e-9));
            if let Some((k, (d, _, limited, sin_cos))) = nearest
                && unsolved_bound.is_none_or(|bound| d < bound)
            {
                let frames = kinematics::frames_of(&sin_cos);
                if kinematics::matches(&frames[6], &pose) {
                    return Some((limited, frames));
                }
                solved[k] = None;
                continue;
            }
            let &(_, b) = order.get(next)?;
            next += 1;
            let branch = &branches[b];
            for (k, (q, sin_cos)) in branch.candidates().into_iter().enumerate() {
                if let Some(limited) = kinematics::within_limits(&q, reference, &min, &max) {
                    solved[count] =
                        Some((distance(&limited, reference), branch.first + k, limited, sin_cos));
                    count += 1;
                }
            }
        }
    }

    /// World-frame capsules of the links and the cup for joints `q`.
    pub fn capsules(&self, q: &Joints) -> Vec<Capsule> {
        self.capsules_of(&kinematics::frames(q))
    }

    /// The capsules for the joint frames `frames` ([`kinematics::frames`]).
    fn capsules_of(&self, frames: &[Transform; 7]) -> Vec<Capsule> {
        let base = Vec3::from(self.config.base_m);
        let origin =
            |t: &Transform| Vec3::new(t[0][3] as f32, t[1][3] as f32, t[2][3] as f32) + base;
        let mut out = Vec::with_capacity(6);
        for (i, radius) in LINK_RADII.iter().enumerate() {
            let (a, mut b) = (origin(&frames[i + 1]), origin(&frames[i + 2]));
            if i == LINK_RADII.len() - 1 {
                // Wrist 3 ends flat at the flange: pull the segment end back by the radius so
                // the capsule's cap does not reach past the flange face.
                let length = (b - a).length();
                if length > *radius {
                    b = a + (b - a) * ((length - radius) / length);
                }
            }
            out.push(Capsule { a, b, radius: *radius });
        }
        let flange = &frames[6];
        let axis = Vec3::new(flange[0][2] as f32, flange[1][2] as f32, flange[2][2] as f32);
        let start = origin(flange);
        let length = (self.config.tool_length_m - BELLOWS_M).max(0.0);
        out.push(Capsule { a: start, b: start + axis * length, radius: self.cup_radius });
        out
    }

    /// The first (capsule, obstacle) pair in contact at joints `q`: capsules 0–4 are the links
    /// from the upper arm to wrist 3, 5 the cup; obstacle 0 is the table, 1 the basket floor,
    /// 2–5 its walls.
    pub fn first_contact(&self, q: &Joints) -> Option<(usize, usize)> {
        self.first_contact_of(&kinematics::frames(q))
    }

    fn first_contact_of(&self, frames: &[Transform; 7]) -> Option<(usize, usize)> {
        self.capsules_of(frames).iter().enumerate().find_map(|(i, c)| {
            (self.obstacles.iter().zip(&self.obstacle_bounds))
                .position(|(o, bounds)| c.may_meet(bounds) && o.touches(c))
                .map(|o| (i, o))
        })
    }

    /// Plans the approach to a grasp `point` with (clipped) `normal`: pre-grasp above, then
    /// `approach_m` out along the normal, then `overshoot_m` past the surface, with
    /// `interpolation_steps` checked poses between waypoints.
    pub fn approach(&self, point: Vec3, normal: Vec3) -> Approach {
        self.approach_with_contact(point, normal).0
    }

    /// [`Self::approach`], and on a collision the first (capsule, obstacle) pair in contact
    /// (numbered as in [`Self::first_contact`]).
    pub fn approach_with_contact(
        &self,
        point: Vec3,
        normal: Vec3,
    ) -> (Approach, Option<(usize, usize)>) {
        self.approach_solved_by(point, normal, Self::solve_with_frames)
    }

    /// [`Self::approach_with_contact`] with `solve` as the IK of every pose.
    fn approach_solved_by(
        &self,
        point: Vec3,
        normal: Vec3,
        solve: impl Fn(&Self, Vec3, Vec3, &Joints) -> Option<(Joints, [Transform; 7])>,
    ) -> (Approach, Option<(usize, usize)>) {
        let c = &self.config;
        let waypoints = [
            point + Vec3::Z * c.pregrasp_height_m,
            point + normal * c.approach_m,
            point - normal * c.overshoot_m,
        ];
        let mut joints = self.home;
        let mut previous = waypoints[0];
        for (w, target) in waypoints.iter().enumerate() {
            let steps = if w == 0 { 1 } else { c.interpolation_steps + 1 };
            for s in 1..=steps {
                let p = previous + (*target - previous) * (s as f32 / steps as f32);
                let frames = match solve(self, p, normal, &joints) {
                    Some((q, frames)) => {
                        joints = q;
                        frames
                    }
                    None => return (Approach::IkFailure, None),
                };
                if c.check_collisions
                    && let Some(contact) = self.first_contact_of(&frames)
                {
                    return (Approach::Collision, Some(contact));
                }
            }
            previous = *target;
        }
        (Approach::Clear(joints), None)
    }
}

fn distance(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

#[cfg(test)]
mod solver_tests;
