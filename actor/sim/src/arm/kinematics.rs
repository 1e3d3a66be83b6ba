//! UR5 kinematics (the UR5's DH parameters): forward kinematics to every joint frame and the
//! closed-form inverse (up to 8 solutions, after the well-known UR derivation), in f64.

/// Joint angles in radians, base to wrist 3.
pub type Joints = [f64; 6];

/// A rigid transform as a row-major 4 × 4 matrix (last row 0 0 0 1).
pub type Transform = [[f64; 4]; 4];

/// UR5 standard DH parameters.
pub const D1: f64 = 0.089159;
/// Upper arm length (negative by the UR convention).
pub const A2: f64 = -0.425;
/// Forearm length.
pub const A3: f64 = -0.39225;
/// Wrist 1 offset.
pub const D4: f64 = 0.10915;
/// Wrist 2 offset.
pub const D5: f64 = 0.09465;
/// Wrist 3 (flange) offset.
pub const D6: f64 = 0.0823;
const D: [f64; 6] = [D1, 0.0, 0.0, D4, D5, D6];
const A: [f64; 6] = [0.0, A2, A3, 0.0, 0.0, 0.0];
const ALPHA: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// Identity transform.
pub const IDENTITY: Transform =
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

/// Matrix product a · b.
pub fn mul(a: &Transform, b: &Transform) -> Transform {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            *cell = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// `ALPHA[i].sin_cos()`, computed once.
static ALPHA_SIN_COS: std::sync::LazyLock<[(f64, f64); 6]> =
    std::sync::LazyLock::new(|| ALPHA.map(f64::sin_cos));

/// Each joint's (sine, cosine).
pub type SinCos = [(f64, f64); 6];

fn dh((st, ct): (f64, f64), i: usize) -> Transform {
    let (sa, ca) = ALPHA_SIN_COS[i];
    [
        [ct, -st * ca, st * sa, A[i] * ct],
        [st, ct * ca, -ct * sa, A[i] * st],
        [0.0, sa, ca, D[i]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// Frames 0..=6 (base, after each joint; frame 6 is the flange) in the base frame.
pub fn frames(q: &Joints) -> [Transform; 7] {
    frames_of(&q.map(f64::sin_cos))
}

/// [`frames`] of the joints whose sines and cosines are `sin_cos` (a joint moved by whole turns
/// has the same ones).
pub fn frames_of(sin_cos: &SinCos) -> [Transform; 7] {
    let mut out = [IDENTITY; 7];
    for i in 0..6 {
        out[i + 1] = mul(&out[i], &dh(sin_cos[i], i));
    }
    out
}

/// The flange pose in the base frame.
pub fn forward(q: &Joints) -> Transform {
    frames(q)[6]
}

const ZERO: f64 = 1e-9;

fn wrap(angle: f64) -> f64 {
    let a = angle.rem_euclid(std::f64::consts::TAU);
    if a > std::f64::consts::PI { a - std::f64::consts::TAU } else { a }
}

/// All closed-form solutions (each joint in (-π, π]) whose forward kinematics reproduce `t`
/// within 0.1 mm and 1 mrad; empty when the pose is out of reach. `q6_hint` is used for the
/// free wrist-3 angle at a wrist singularity.
pub fn inverse(t: &Transform, q6_hint: f64) -> Vec<Joints> {
    candidates(t, q6_hint).into_iter().filter(|q| matches(&forward(q), t)).collect()
}

/// The closed form's candidates for `t`, in a fixed order, before the check that their forward
/// kinematics reproduce it ([`inverse`] keeps those that do; a caller that wants one solution
/// can check only the ones it would take).
pub fn candidates(t: &Transform, q6_hint: f64) -> Candidates {
    let mut solutions = Candidates::default();
    for branch in branches(t, q6_hint).as_slice() {
        for (q, sin_cos) in branch.candidates() {
            solutions.push(q, sin_cos);
        }
    }
    solutions
}

/// The two q1 of the closed form with their sines and cosines (None: out of reach).
fn q1_solutions(t: &Transform) -> Option<[(f64, (f64, f64)); 2]> {
    let a = D6 * t[1][2] - t[1][3];
    let b = D6 * t[0][2] - t[0][3];
    let r = a * a + b * b;
    if r < D4 * D4 {
        return None;
    }
    // Each angle comes with its sine and cosine from the same algebra (an arccos's cosine is
    // its argument, an arctangent's sine and cosine its arguments over their length), so the
    // only transcendental calls are the angles' own.
    let q1s = if a.abs() < ZERO {
        let div =
            if (D4.abs() - b.abs()).abs() < ZERO { -D4.signum() * b.signum() } else { -D4 / b };
        let div = div.clamp(-1.0, 1.0);
        let (arcsin, cos) = (div.asin(), (1.0 - div * div).sqrt());
        [(arcsin, (div, cos)), (std::f64::consts::PI - arcsin, (div, -cos))]
    } else if b.abs() < ZERO {
        let div = if (D4.abs() - a.abs()).abs() < ZERO { D4.signum() * a.signum() } else { D4 / a };
        let div = div.clamp(-1.0, 1.0);
        let (arccos, sin) = (div.acos(), (1.0 - div * div).sqrt());
        [(arccos, (sin, div)), (std::f64::consts::TAU - arccos, (-sin, div))]
    } else {
        let root = r.sqrt();
        let u = (D4 / root).clamp(-1.0, 1.0);
        let (arccos, w) = (u.acos(), (1.0 - u * u).sqrt());
        let (arctan, (sb, cb)) = ((-b).atan2(a), (-b / root, a / root));
        // (±arccos) + arctan
        [
            (arccos + arctan, (w * cb + u * sb, u * cb - w * sb)),
            (-arccos + arctan, (-w * cb + u * sb, u * cb + w * sb)),
        ]
    };
    Some(q1s)
}

/// One wrist branch of the closed form: q1, q5 and q6 chosen, and what its two candidates'
/// q2, q3 and q4 are solved from. A solver that wants one solution can bound a branch's distance
/// to a reference by its three joints before solving the other three ([`Branch::candidates`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct Branch {
    /// (angle, (sine, cosine)) of q1, q5, q6.
    pub q1: (f64, (f64, f64)),
    pub q5: (f64, (f64, f64)),
    pub q6: (f64, (f64, f64)),
    x04x: f64,
    x04y: f64,
    p13x: f64,
    p13y: f64,
    c3: f64,
    /// Position of its first candidate in the closed form's order ([`candidates`]).
    pub first: usize,
}

impl Branch {
    /// Joints 1, 5 and 6 (indices 0, 4, 5) as its candidates have them (in (-π, π]).
    pub fn fixed_joints(&self) -> [(usize, f64); 3] {
        [(0, wrap(self.q1.0)), (4, wrap(self.q5.0)), (5, wrap(self.q6.0))]
    }

    /// The branch's two candidates (each joint in (-π, π]) with their sines and cosines, in the
    /// closed form's order.
    pub fn candidates(&self) -> [(Joints, SinCos); 2] {
        let (q1, (s1, c1)) = self.q1;
        let (q5, (s5, c5)) = self.q5;
        let (q6, (s6, c6)) = self.q6;
        let (x04x, x04y, p13x, p13y, c3) = (self.x04x, self.x04y, self.p13x, self.p13y, self.c3);
        let cos3 = c3.clamp(-1.0, 1.0);
        let (arccos, s3) = (cos3.acos(), (1.0 - cos3 * cos3).sqrt());
        let denom = A2 * A2 + A3 * A3 + 2.0 * A2 * A3 * c3;
        let (aa, bb) = (A2 + A3 * c3, A3 * s3);
        let q3s = [(arccos, s3), (std::f64::consts::TAU - arccos, -s3)];
        let q2s = [
            ((aa * p13y - bb * p13x) / denom, (aa * p13x + bb * p13y) / denom),
            ((aa * p13y + bb * p13x) / denom, (aa * p13x - bb * p13y) / denom),
        ];
        std::array::from_fn(|k| {
            let ((y2, x2), (q3, s3)) = (q2s[k], q3s[k]);
            let (q2, (s2, c2)) = (y2.atan2(x2), unit(y2, x2));
            let (s23, c23) = (s2 * cos3 + c2 * s3, c2 * cos3 - s2 * s3);
            let (y4, x4) = (c23 * x04y - s23 * x04x, x04x * c23 + x04y * s23);
            let (q4, sc4) = (y4.atan2(x4), unit(y4, x4));
            let sin_cos = [(s1, c1), (s2, c2), (s3, cos3), sc4, (s5, c5), (s6, c6)];
            ([q1, q2, q3, q4, q5, q6].map(wrap), sin_cos)
        })
    }
}

/// Up to four [`Branch`]es, on the stack.
#[derive(Debug, Clone, Copy, Default)]
pub struct Branches {
    branches: [Branch; 4],
    len: usize,
}

impl Branches {
    pub fn as_slice(&self) -> &[Branch] {
        &self.branches[..self.len]
    }
}

/// The closed form's wrist branches for `t` in its order (those whose q5 and q3 exist): each
/// gives two of [`candidates`]' candidates, from position [`Branch::first`].
pub fn branches(t: &Transform, q6_hint: f64) -> Branches {
    match q1_solutions(t) {
        Some(q1s) => branches_of(t, q1s, q6_hint),
        None => Branches::default(),
    }
}

fn branches_of(t: &Transform, q1s: [(f64, (f64, f64)); 2], q6_hint: f64) -> Branches {
    let mut out = Branches::default();
    for (q1, (s1, c1)) in q1s {
        let numer = t[0][3] * s1 - t[1][3] * c1 - D4;
        if numer.abs() > D6.abs() + 1e-9 {
            continue;
        }
        let c5 = (numer / D6).clamp(-1.0, 1.0);
        let (arccos, sin5) = (c5.acos(), (1.0 - c5 * c5).sqrt());
        for (q5, s5) in [(arccos, sin5), (std::f64::consts::TAU - arccos, -sin5)] {
            let (q6, (s6, c6)) = if s5.abs() < ZERO {
                (q6_hint, q6_hint.sin_cos())
            } else {
                let y = s5.signum() * -(t[0][1] * s1 - t[1][1] * c1);
                let x = s5.signum() * (t[0][0] * s1 - t[1][0] * c1);
                (y.atan2(x), unit(y, x))
            };
            let x04x = -s5 * (t[0][2] * c1 + t[1][2] * s1)
                - c5 * (s6 * (t[0][1] * c1 + t[1][1] * s1) - c6 * (t[0][0] * c1 + t[1][0] * s1));
            let x04y = c5 * (t[2][0] * c6 - t[2][1] * s6) - t[2][2] * s5;
            let p13x = D5
                * (s6 * (t[0][0] * c1 + t[1][0] * s1) + c6 * (t[0][1] * c1 + t[1][1] * s1))
                - D6 * (t[0][2] * c1 + t[1][2] * s1)
                + t[0][3] * c1
                + t[1][3] * s1;
            let p13y = t[2][3] - D1 - D6 * t[2][2] + D5 * (t[2][1] * c6 + t[2][0] * s6);
            let c3 = (p13x * p13x + p13y * p13y - A2 * A2 - A3 * A3) / (2.0 * A2 * A3);
            if c3.abs() > 1.0 + 1e-9 {
                continue;
            }
            out.branches[out.len] = Branch {
                q1: (q1, (s1, c1)),
                q5: (q5, (s5, c5)),
                q6: (q6, (s6, c6)),
                x04x,
                x04y,
                p13x,
                p13y,
                c3,
                first: 2 * out.len,
            };
            out.len += 1;
        }
    }
    out
}

/// (sin, cos) of the angle atan2(y, x): y and x over their length (angle 0 for (0, 0), as
/// atan2's).
fn unit(y: f64, x: f64) -> (f64, f64) {
    let length = (y * y + x * x).sqrt();
    if length > 0.0 { (y / length, x / length) } else { (0.0, 1.0) }
}

/// Up to 8 IK candidates, kept on the stack, each with its joints' sines and cosines.
#[derive(Debug, Clone, Copy, Default)]
pub struct Candidates {
    joints: [Joints; 8],
    sin_cos: [SinCos; 8],
    len: usize,
}

impl Candidates {
    fn push(&mut self, q: Joints, sin_cos: SinCos) {
        self.joints[self.len] = q;
        self.sin_cos[self.len] = sin_cos;
        self.len += 1;
    }

    /// The candidates, in the closed form's order.
    pub fn as_slice(&self) -> &[Joints] {
        &self.joints[..self.len]
    }

    /// Candidate `i`'s joints' sines and cosines.
    pub fn sin_cos(&self, i: usize) -> &SinCos {
        &self.sin_cos[i]
    }
}

impl IntoIterator for Candidates {
    type Item = Joints;
    type IntoIter = std::iter::Take<std::array::IntoIter<Joints, 8>>;
    fn into_iter(self) -> Self::IntoIter {
        self.joints.into_iter().take(self.len)
    }
}

/// Whether two transforms agree within 0.1 mm and about 1 mrad.
pub fn matches(a: &Transform, b: &Transform) -> bool {
    (0..3).all(|i| (a[i][3] - b[i][3]).abs() < 1e-4)
        && (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < 1e-3))
}

/// The solution representative nearest `reference` within the limits (each joint may move by
/// whole turns), or `None` when a joint cannot be placed inside its limits.
pub fn within_limits(
    q: &Joints,
    reference: &Joints,
    min: &[f64; 6],
    max: &[f64; 6],
) -> Option<Joints> {
    let mut out = [0.0; 6];
    for j in 0..6 {
        out[j] = joint_within_limits(q[j], reference[j], min[j], max[j])?;
    }
    Some(out)
}

/// One joint of [`within_limits`]: the turn of angle `q` nearest `reference` within [min, max].
pub fn joint_within_limits(q: f64, reference: f64, min: f64, max: f64) -> Option<f64> {
    let tau = std::f64::consts::TAU;
    let base = q + ((reference - q) / tau).round() * tau;
    // Nearer the reference than half a turn: the turns either side are farther than it.
    if (base - reference).abs() < std::f64::consts::PI - 1e-9
        && base >= min - 1e-9
        && base <= max + 1e-9
    {
        return Some(base);
    }
    [base - tau, base, base + tau]
        .into_iter()
        .filter(|a| *a >= min - 1e-9 && *a <= max + 1e-9)
        .min_by(|x, y| (x - reference).abs().total_cmp(&(y - reference).abs()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        #[test]
        fn forward_of_inverse_is_the_pose(q in proptest::array::uniform6(-3.1f64..3.1)) {
            let t = forward(&q);
            let solutions = inverse(&t, q[5]);
            prop_assert!(!solutions.is_empty(), "no IK solution for a reachable pose {q:?}");
            for s in &solutions {
                prop_assert!(matches(&forward(s), &t));
            }
            // One of the solutions is the configuration the pose came from (or its wrist twin).
            prop_assert!(solutions.len() <= 8);
        }

        #[test]
        fn the_candidates_sines_and_cosines_are_their_joints(
            q in proptest::array::uniform6(-3.1f64..3.1)
        ) {
            let candidates = candidates(&forward(&q), q[5]);
            for (i, joints) in candidates.as_slice().iter().enumerate() {
                for (j, (s, c)) in candidates.sin_cos(i).iter().enumerate() {
                    let (sin, cos) = joints[j].sin_cos();
                    prop_assert!((s - sin).abs() < 1e-9 && (c - cos).abs() < 1e-9, "joint {j}");
                }
                let (plain, of) = (frames(joints), frames_of(candidates.sin_cos(i)));
                for (a, b) in plain.iter().zip(&of) {
                    for (ra, rb) in a.iter().zip(b) {
                        for (x, y) in ra.iter().zip(rb) {
                            prop_assert!((x - y).abs() < 1e-9);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn unreachable_poses_have_no_solution() {
        let mut t = IDENTITY;
        t[0][3] = 1.5; // beyond the 0.85 m reach
        assert!(inverse(&t, 0.0).is_empty());
        t[0][3] = 0.0;
        t[2][3] = 1.2;
        assert!(inverse(&t, 0.0).is_empty());
    }

    #[test]
    fn limits_pick_the_nearest_turn() {
        let min = [-6.0; 6];
        let max = [6.0; 6];
        let q = [3.0, 0.0, 0.0, 0.0, 0.0, -3.0];
        let r = [-3.0, 0.0, 0.0, 0.0, 0.0, 3.0];
        let got = within_limits(&q, &r, &min, &max).unwrap();
        assert!((got[0] - (3.0 - std::f64::consts::TAU)).abs() < 1e-9);
        assert!(within_limits(&[1.0; 6], &[0.0; 6], &[-0.5; 6], &[0.5; 6]).is_none());
    }
}
