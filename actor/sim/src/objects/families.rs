//! The procedural object families: each generator draws one instance, 3–15 cm, as a
//! list of convex point sets (the physics hulls; their surfaces are also the render mesh).
//!
//! Every instance is suction-pickable by construction (see [`crate::pickability`]): the faces an
//! object can rest under are at least [`MIN_FACE_M`] wide, so the cup's seven-ray pattern fits
//! on them. Arms, rims and the tops of frusta are drawn no narrower; curved surfaces (cylinders,
//! capsules, ellipsoids, bottles) have radii at which the rim rays stay within range. The novel
//! families differ from the train families in shape, not in pickability: a T (not an L), a bent
//! chain of three capsules, an irregular convex blob and a flat ring with a hole through it.

use crate::rng::SimRng;
use rapier3d::math::{Mat3, Vec3};
use std::f32::consts::{PI, TAU};

/// The narrowest flat face a generator makes for an object to rest under, metres. The cup's
/// seven rays span 22 mm (`sim.suction.ray_offset_m` 11 mm each side of the centre ray) and the
/// action cells that aim them are about 7 mm apart on the basket floor (2 px of 128² at 0.5 m),
/// so a face 32 mm wide always has a cell whose whole pattern lands on it. Measured with the
/// oracle: L-shapes with 20–35 mm wide, 15–30 mm thick arms were picked in 65–100 % of single
/// drops (flat, and standing on an edge), with arms at least 32 mm each way in every drop.
pub const MIN_FACE_M: f32 = 0.032;

/// One convex piece: a point cloud whose hull is the piece.
pub type Piece = Vec<Vec3>;

/// A family generator.
pub type Generator = fn(&mut SimRng) -> Vec<Piece>;

/// Families used in train and test.
pub const TRAIN_FAMILIES: &[(&str, Generator)] = &[
    ("box", box_family),
    ("cylinder", cylinder),
    ("ellipsoid", ellipsoid),
    ("capsule", capsule),
    ("frustum", frustum),
    ("bottle", bottle),
    ("mug", mug),
    ("bowl", bowl),
    ("l_shape", l_shape),
];

/// Families held out for the novel split.
pub const NOVEL_FAMILIES: &[(&str, Generator)] =
    &[("t_shape", t_shape), ("capsule_chain", capsule_chain), ("blob", blob), ("ring", ring)];

fn cuboid(half: Vec3, centre: Vec3) -> Piece {
    let mut p = Vec::with_capacity(8);
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                p.push(centre + half * Vec3::new(sx, sy, sz));
            }
        }
    }
    p
}

/// Points of an elliptic ring at height z.
fn ring_points(out: &mut Piece, n: usize, rx: f32, ry: f32, z: f32, phase: f32) {
    for i in 0..n {
        let a = phase + TAU * i as f32 / n as f32;
        out.push(Vec3::new(rx * a.cos(), ry * a.sin(), z));
    }
}

fn ellipsoid_points(r: Vec3, centre: Vec3, lat: usize, lon: usize) -> Piece {
    let mut p = vec![centre + Vec3::new(0.0, 0.0, r.z), centre - Vec3::new(0.0, 0.0, r.z)];
    for i in 1..lat {
        let theta = PI * i as f32 / lat as f32;
        for j in 0..lon {
            let phi = TAU * j as f32 / lon as f32;
            let d = Vec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            p.push(centre + d * r);
        }
    }
    p
}

fn sphere_points(out: &mut Piece, centre: Vec3, r: f32) {
    out.extend(ellipsoid_points(Vec3::splat(r), centre, 4, 8));
}

fn box_family(rng: &mut SimRng) -> Vec<Piece> {
    let half = Vec3::new(rng.range(0.02, 0.07), rng.range(0.015, 0.05), rng.range(0.015, 0.04));
    vec![cuboid(half, Vec3::ZERO)]
}

fn cylinder(rng: &mut SimRng) -> Vec<Piece> {
    let r = rng.range(0.018, 0.045);
    let h = rng.range(0.03, 0.12);
    let mut p = Vec::new();
    ring_points(&mut p, 16, r, r, -h / 2.0, 0.0);
    ring_points(&mut p, 16, r, r, h / 2.0, 0.0);
    vec![p]
}

fn ellipsoid(rng: &mut SimRng) -> Vec<Piece> {
    let r = Vec3::new(rng.range(0.02, 0.06), rng.range(0.018, 0.045), rng.range(0.015, 0.04));
    vec![ellipsoid_points(r, Vec3::ZERO, 7, 12)]
}

fn capsule(rng: &mut SimRng) -> Vec<Piece> {
    let r = rng.range(0.015, 0.03);
    let half = rng.range(0.015, 0.05);
    let mut p = Vec::new();
    sphere_points(&mut p, Vec3::new(-half, 0.0, 0.0), r);
    sphere_points(&mut p, Vec3::new(half, 0.0, 0.0), r);
    vec![p]
}

fn frustum(rng: &mut SimRng) -> Vec<Piece> {
    let r0 = rng.range(0.025, 0.05);
    let h = rng.range(0.03, 0.09);
    // The top disk is never narrower than a face may be (a cone's tip holds no cup), and the
    // side leans at most 20° from the axis: a frustum on its side then shows a top line at most
    // 40° from level (a steeper one tilts the cup towards the robot, whose forearm then
    // touches the near wall).
    let r1 = (r0 * rng.range(0.4, 0.75))
        .max(MIN_FACE_M / 2.0 + 0.001)
        .max(r0 - h * 20f32.to_radians().tan());
    let mut p = Vec::new();
    ring_points(&mut p, 16, r0, r0, -h / 2.0, 0.0);
    ring_points(&mut p, 16, r1, r1, h / 2.0, 0.0);
    vec![p]
}

fn bottle(rng: &mut SimRng) -> Vec<Piece> {
    let r = rng.range(0.02, 0.035);
    let body = rng.range(0.05, 0.08);
    let shoulder = rng.range(0.015, 0.03);
    let neck_r = r * rng.range(0.3, 0.5);
    let neck = rng.range(0.015, 0.03);
    let z0 = -(body + shoulder + neck) / 2.0;
    let mut a = Vec::new();
    ring_points(&mut a, 14, r, r, z0, 0.0);
    ring_points(&mut a, 14, r, r, z0 + body, 0.0);
    let mut b = Vec::new();
    ring_points(&mut b, 14, r, r, z0 + body, 0.0);
    ring_points(&mut b, 14, neck_r, neck_r, z0 + body + shoulder, 0.0);
    let mut c = Vec::new();
    ring_points(&mut c, 10, neck_r, neck_r, z0 + body + shoulder, 0.0);
    ring_points(&mut c, 10, neck_r, neck_r, z0 + body + shoulder + neck, 0.0);
    vec![a, b, c]
}

/// Wall segments of an open vessel between radii at the bottom and the top.
fn vessel_wall(
    pieces: &mut Vec<Piece>,
    n: usize,
    r_bottom: f32,
    r_top: f32,
    z0: f32,
    z1: f32,
    t: f32,
) {
    for i in 0..n {
        let a0 = TAU * i as f32 / n as f32;
        let a1 = TAU * (i + 1) as f32 / n as f32;
        let mut p = Vec::new();
        for (r, z) in [(r_bottom, z0), (r_top, z1)] {
            for a in [a0, a1] {
                let d = Vec3::new(a.cos(), a.sin(), 0.0);
                p.push(d * r + Vec3::Z * z);
                p.push(d * (r - t) + Vec3::Z * z);
            }
        }
        pieces.push(p);
    }
}

fn mug(rng: &mut SimRng) -> Vec<Piece> {
    let r = rng.range(0.03, 0.045);
    let h = rng.range(0.06, 0.1);
    let t = 0.006;
    let mut pieces = Vec::new();
    let mut bottom = Vec::new();
    ring_points(&mut bottom, 16, r, r, -h / 2.0, 0.0);
    ring_points(&mut bottom, 16, r, r, -h / 2.0 + t, 0.0);
    pieces.push(bottom);
    vessel_wall(&mut pieces, 10, r, r, -h / 2.0 + t, h / 2.0, t);
    // The handle: three bars outside the wall at +x.
    let reach = rng.range(0.02, 0.03);
    let (zl, zh) = (-h / 4.0, h / 4.0);
    pieces.push(cuboid(
        Vec3::new(reach / 2.0, 0.005, 0.005),
        Vec3::new(r + reach / 2.0 - 0.003, 0.0, zh),
    ));
    pieces.push(cuboid(
        Vec3::new(reach / 2.0, 0.005, 0.005),
        Vec3::new(r + reach / 2.0 - 0.003, 0.0, zl),
    ));
    pieces.push(cuboid(
        Vec3::new(0.005, 0.005, (zh - zl) / 2.0 + 0.005),
        Vec3::new(r + reach, 0.0, 0.0),
    ));
    pieces
}

fn bowl(rng: &mut SimRng) -> Vec<Piece> {
    let r_top = rng.range(0.045, 0.07);
    let r_bottom = r_top * rng.range(0.4, 0.6);
    let h = rng.range(0.03, 0.05);
    let t = 0.006;
    let mut pieces = Vec::new();
    let mut bottom = Vec::new();
    ring_points(&mut bottom, 16, r_bottom, r_bottom, -h / 2.0, 0.0);
    ring_points(&mut bottom, 16, r_bottom, r_bottom, -h / 2.0 + t, 0.0);
    pieces.push(bottom);
    vessel_wall(&mut pieces, 12, r_bottom, r_top, -h / 2.0, h / 2.0, t);
    pieces
}

fn l_shape(rng: &mut SimRng) -> Vec<Piece> {
    let len_a = rng.range(0.07, 0.13);
    let len_b = rng.range(0.04, 0.09);
    // Arm width and thickness both at least a face: an L (or T) standing on its edge rests
    // on both arms and stays up, so its edge must hold the cup too.
    let w = rng.range(MIN_FACE_M, 0.045);
    let t = rng.range(MIN_FACE_M, 0.04);
    vec![
        cuboid(Vec3::new(len_a / 2.0, w / 2.0, t / 2.0), Vec3::new(len_a / 2.0, 0.0, 0.0)),
        cuboid(
            Vec3::new(w / 2.0, len_b / 2.0, t / 2.0),
            Vec3::new(w / 2.0, w / 2.0 + len_b / 2.0, 0.0),
        ),
    ]
}

fn t_shape(rng: &mut SimRng) -> Vec<Piece> {
    let bar = rng.range(0.09, 0.13);
    let stem = rng.range(0.04, 0.08);
    // Arm width and thickness both at least a face: an L (or T) standing on its edge rests
    // on both arms and stays up, so its edge must hold the cup too.
    let w = rng.range(MIN_FACE_M, 0.045);
    let t = rng.range(MIN_FACE_M, 0.04);
    vec![
        cuboid(Vec3::new(bar / 2.0, w / 2.0, t / 2.0), Vec3::ZERO),
        cuboid(Vec3::new(w / 2.0, stem / 2.0, t / 2.0), Vec3::new(0.0, w / 2.0 + stem / 2.0, 0.0)),
    ]
}

fn capsule_chain(rng: &mut SimRng) -> Vec<Piece> {
    let r = rng.range(0.012, 0.02);
    let seg = rng.range(0.025, 0.04);
    let mut joint = Vec3::ZERO;
    let mut heading = 0.0f32;
    let mut pieces = Vec::new();
    for _ in 0..3 {
        let next = joint + Vec3::new(heading.cos(), heading.sin(), 0.0) * seg;
        let mut p = Vec::new();
        sphere_points(&mut p, joint, r);
        sphere_points(&mut p, next, r);
        pieces.push(p);
        joint = next;
        heading += rng.range(0.5, 1.2) * if rng.unit() < 0.5 { 1.0 } else { -1.0 };
    }
    pieces
}

/// An irregular convex blob: the hull of 40 random directions on an ellipsoid, each pushed in
/// by up to 10 % (a flatter hull than an ellipsoid's grid, with facets of random size).
fn blob(rng: &mut SimRng) -> Vec<Piece> {
    let scale = Vec3::new(rng.range(0.03, 0.06), rng.range(0.025, 0.05), rng.range(0.022, 0.04));
    let mut p = Vec::new();
    for _ in 0..40 {
        let d = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or(Vec3::X);
        p.push(d * scale * rng.range(0.9, 1.0));
    }
    p.extend(cuboid(scale * 0.3, Vec3::ZERO));
    vec![p]
}

/// A flat ring (a washer): twelve annular sectors around a hole, the rim wider than a face must
/// be, so the cup holds on its top or bottom face but not over the hole.
fn ring(rng: &mut SimRng) -> Vec<Piece> {
    let hole = rng.range(0.012, 0.022);
    let rim = rng.range(MIN_FACE_M + 0.004, 0.048);
    let t = rng.range(0.024, 0.036);
    let outer = hole + rim;
    let n = 12;
    let mut pieces = Vec::new();
    for i in 0..n {
        let a0 = TAU * i as f32 / n as f32;
        let a1 = TAU * (i + 1) as f32 / n as f32;
        let mut p = Vec::new();
        for a in [a0, a1] {
            let radial = Vec3::new(a.cos(), a.sin(), 0.0);
            for r in [hole, outer] {
                for z in [-t / 2.0, t / 2.0] {
                    p.push(radial * r + Vec3::Z * z);
                }
            }
        }
        pieces.push(p);
    }
    pieces
}

/// Moves the pieces so the origin is the centroid of all their points, and applies a rotation.
pub fn centre_pieces(pieces: &mut [Piece], rotation: Mat3) {
    let count: usize = pieces.iter().map(Vec::len).sum();
    let centroid = pieces.iter().flatten().copied().sum::<Vec3>() / count.max(1) as f32;
    for p in pieces.iter_mut().flatten() {
        *p = rotation * (*p - centroid);
    }
}
