//! Synthetic scenes: a CPU ray caster of random textured rooms with exact depth.
//!
//! This is the project's own training and test data (like the paper's Scenes11):
//! every scene is a pure function of its seed and size, so the same seed gives
//! byte-identical files on every machine.
//!
//! # What a scene holds
//! - A room (an axis-aligned box seen from inside: floor, ceiling, four walls) and
//!   4-12 primitives: boxes (rotated about the vertical axis and tilted), spheres
//!   and flat rectangles of any orientation, placed in the reference camera's view
//!   0.8-4.5 m away.
//! - Each surface has a procedural texture: multi-octave value noise, stripes at an
//!   angle, a checkerboard, or a solid colour, always with fine noise on top so
//!   every surface has something to match, in two random colours.
//! - With a [`TextureBank`] ([`generate_with`], `corrdepth train --photo-textures`),
//!   about 60 % of the surfaces instead show a photograph, tiled over 0.5-2 m with a
//!   random offset (drawn from a random stream of its own, so the geometry, cameras
//!   and every other draw of the seed are unchanged). `corrdepth synth`, the bundled
//!   fixtures, calibration and the synthetic test set stay procedural.
//! - Lambertian shading from one directional light plus ambient, with a per-frame
//!   exposure gain in `[0.9, 1.1]` (lighting variation between views).
//! - Cameras: a reference camera with a horizontal field of view of 55-75 deg
//!   looking in a random direction (pitch within ±20 deg), and `sources` cameras
//!   displaced by 5-30 cm in a random direction and rotated by up to 10 deg about a
//!   random axis.
//!
//! # Rendering
//! Colour is averaged over `supersample^2` rays per pixel on a regular sub-pixel
//! grid (anti-aliased edges); depth is the camera-frame `z` of the surface hit by
//! the ray through the pixel centre, exact up to f64 rounding. World frame = the
//! camera convention: x right, y down, z forward. Images are stored with a 2.2
//! gamma.

mod surface;
mod vec3;
mod world;

use crate::rng::Rng;
use surface::{Material, PhotoMap, PHOTO_STREAM};
use vec3::{add, cross, mm, mv, norm, scale, sub, M3, V3};
use world::{Shape, World};

pub use surface::TextureBank;
pub use vec3::axis_angle;

/// What to generate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynthConfig {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Source views per scene (the reference is frame 0).
    pub sources: usize,
    /// Rays per pixel along each axis for colour.
    pub supersample: usize,
}

impl Default for SynthConfig {
    /// 160x128 (the `tiny` input), 4 sources, 3x3 supersampling.
    fn default() -> Self {
        SynthConfig {
            width: 160,
            height: 128,
            sources: 4,
            supersample: 3,
        }
    }
}

/// One rendered view.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// RGB, 8 bits per channel, row-major `height x width x 3`.
    pub rgb: Vec<u8>,
    /// Camera-frame depth in metres, row-major `height x width`.
    pub depth: Vec<f32>,
    /// Intrinsics `(fx, fy, cx, cy)`, pixels.
    pub k: [f64; 4],
    /// Camera-to-world pose, row-major 4x4.
    pub pose: [[f64; 4]; 4],
}

/// A rendered scene: frame 0 is the reference, frames 1.. the sources.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// The seed it was generated from.
    pub seed: u64,
    /// The views.
    pub frames: Vec<Frame>,
}

/// A camera: intrinsics and camera-to-world rotation and centre.
#[derive(Clone, Copy, Debug)]
struct Camera {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    r: M3,
    t: V3,
}

impl Camera {
    /// World direction of the ray through pixel `(x, y)`, scaled so that its
    /// camera-frame `z` is 1 (so the hit parameter is the depth).
    fn ray(&self, x: f64, y: f64) -> V3 {
        mv(
            &self.r,
            [(x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0],
        )
    }

    fn pose(&self) -> [[f64; 4]; 4] {
        let r = &self.r;
        [
            [r[0][0], r[0][1], r[0][2], self.t[0]],
            [r[1][0], r[1][1], r[1][2], self.t[1]],
            [r[2][0], r[2][1], r[2][2], self.t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

fn random_world(rng: &mut Rng, cam: &Camera, width: usize, height: usize) -> World<'static> {
    let mut materials: Vec<Material> = (0..6).map(|_| Material::random(rng)).collect();
    // Room: the camera stands inside, at least 1.2 m from every face.
    let room_min = [
        cam.t[0] - rng.range(1.5, 4.0),
        cam.t[1] - rng.range(1.2, 2.0),
        cam.t[2] - rng.range(1.5, 4.0),
    ];
    let room_max = [
        cam.t[0] + rng.range(1.5, 4.0),
        cam.t[1] + rng.range(1.2, 1.8),
        cam.t[2] + rng.range(1.5, 4.0),
    ];
    let nobj = 4 + rng.below(9);
    let mut objects = Vec::with_capacity(nobj);
    for _ in 0..nobj {
        let px = rng.range(0.05, 0.95) * width as f64;
        let py = rng.range(0.05, 0.95) * height as f64;
        let dist = rng.range(0.8, 4.5);
        let c = add(cam.t, scale(cam.ray(px, py), dist));
        // Keep every object (a cuboid's half-diagonal is at most 2.6 size) at least
        // 0.5 m from the reference camera, so no camera of the scene (all within
        // 0.3 m of it) ends up inside an object.
        let size = rng.range(0.1, 0.6).min((dist - 0.5) / 2.6);
        let shape = match rng.below(3) {
            0 => {
                let r = mm(
                    &axis_angle([0.0, 1.0, 0.0], rng.range(0.0, std::f64::consts::PI)),
                    &axis_angle([1.0, 0.0, 0.0], rng.range(-0.4, 0.4)),
                );
                Shape::Cuboid {
                    c,
                    r,
                    half: [
                        size * rng.range(0.5, 1.5),
                        size * rng.range(0.5, 1.5),
                        size * rng.range(0.5, 1.5),
                    ],
                }
            }
            1 => Shape::Sphere { c, radius: size },
            _ => {
                // Facing the camera within ~60 degrees.
                let toward = norm(sub(cam.t, c));
                let n = norm(add(toward, scale(rng.unit_vec(), 0.8)));
                let helper = if n[1].abs() < 0.9 {
                    [0.0, 1.0, 0.0]
                } else {
                    [1.0, 0.0, 0.0]
                };
                let e1 = norm(cross(helper, n));
                let e2 = cross(n, e1);
                Shape::Rect {
                    c,
                    e1,
                    e2,
                    a1: size * rng.range(1.0, 2.5),
                    a2: size * rng.range(1.0, 2.5),
                }
            }
        };
        materials.push(Material::random(rng));
        objects.push((shape, materials.len() - 1));
    }
    // Light from above, somewhat frontal.
    let light = norm([
        rng.range(-0.7, 0.7),
        rng.range(-1.0, -0.3),
        rng.range(-0.7, 0.3),
    ]);
    World {
        room_min,
        room_max,
        bank: None,
        room_materials: [0, 1, 2, 3, 4, 5],
        objects,
        materials,
        light,
        ambient: rng.range(0.3, 0.6),
    }
}

/// Generates scene `seed` (deterministic: a pure function of `cfg` and `seed`).
pub fn generate(cfg: &SynthConfig, seed: u64) -> Scene {
    generate_with(cfg, seed, None)
}

/// [`generate`], with photographs from `bank` on some surfaces (module docs);
/// `None` renders exactly [`generate`]'s scene.
pub fn generate_with(cfg: &SynthConfig, seed: u64, bank: Option<&TextureBank>) -> Scene {
    let mut rng = Rng::new(seed, 0x5CE7E);
    let (w, h) = (cfg.width, cfg.height);
    let fov = rng.range(55.0f64, 75.0).to_radians();
    let f = (w as f64 / 2.0) / (fov / 2.0).tan();
    let (cx, cy) = (
        (w as f64 - 1.0) / 2.0 + rng.range(-2.0, 2.0),
        (h as f64 - 1.0) / 2.0 + rng.range(-2.0, 2.0),
    );
    let yaw = rng.range(0.0, 2.0 * std::f64::consts::PI);
    let pitch = rng.range(-20.0f64, 20.0).to_radians();
    let r_ref = mm(
        &axis_angle([0.0, 1.0, 0.0], yaw),
        &axis_angle([1.0, 0.0, 0.0], pitch),
    );
    let reference = Camera {
        fx: f,
        fy: f,
        cx,
        cy,
        r: r_ref,
        t: [
            rng.range(-1.0, 1.0),
            rng.range(-0.3, 0.3),
            rng.range(-1.0, 1.0),
        ],
    };
    let mut world = random_world(&mut rng, &reference, w, h);
    if let Some(b) = bank.filter(|b| !b.is_empty()) {
        let mut photo_rng = Rng::new(seed, PHOTO_STREAM);
        for m in &mut world.materials {
            if photo_rng.f64() < 0.6 {
                m.photo = Some(PhotoMap {
                    index: photo_rng.below(b.len()),
                    size: photo_rng.range(0.5, 2.0),
                    offset: [photo_rng.f64(), photo_rng.f64()],
                });
            }
        }
        world.bank = Some(b);
    }
    let mut cams = vec![reference];
    for _ in 0..cfg.sources {
        let b = scale(rng.unit_vec(), rng.range(0.05, 0.30));
        let dr = axis_angle(rng.unit_vec(), rng.range(0.0, 10.0f64).to_radians());
        cams.push(Camera {
            r: mm(&r_ref, &dr),
            t: add(reference.t, mv(&r_ref, b)),
            ..reference
        });
    }
    let frames = cams
        .iter()
        .map(|cam| {
            let gain = rng.range(0.9, 1.1);
            render(&world, cam, cfg, gain)
        })
        .collect();
    Scene {
        width: w,
        height: h,
        seed,
        frames,
    }
}

fn render(world: &World, cam: &Camera, cfg: &SynthConfig, gain: f64) -> Frame {
    let (w, h) = (cfg.width, cfg.height);
    let ss = cfg.supersample.max(1);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0.0f32; w * h];
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(h.max(1));
    let rows_per = h.div_ceil(threads);
    std::thread::scope(|s| {
        for (rgb_chunk, (depth_chunk, y0)) in rgb
            .chunks_mut(rows_per * w * 3)
            .zip(depth.chunks_mut(rows_per * w).zip((0..h).step_by(rows_per)))
        {
            s.spawn(move || {
                for (ry, (rrow, drow)) in rgb_chunk
                    .chunks_mut(w * 3)
                    .zip(depth_chunk.chunks_mut(w))
                    .enumerate()
                {
                    let y = (y0 + ry) as f64;
                    for x in 0..w {
                        let xf = x as f64;
                        let (_, z) = world.shade(cam.t, cam.ray(xf, y), gain);
                        drow[x] = if z.is_finite() { z as f32 } else { 0.0 };
                        let mut acc = [0.0; 3];
                        for sy in 0..ss {
                            for sx in 0..ss {
                                let ox = (sx as f64 + 0.5) / ss as f64 - 0.5;
                                let oy = (sy as f64 + 0.5) / ss as f64 - 0.5;
                                let (c, _) = world.shade(cam.t, cam.ray(xf + ox, y + oy), gain);
                                acc = add(acc, c);
                            }
                        }
                        for ch in 0..3 {
                            let lin = (acc[ch] / (ss * ss) as f64).clamp(0.0, 1.0);
                            rrow[3 * x + ch] = (lin.powf(1.0 / 2.2) * 255.0).round() as u8;
                        }
                    }
                }
            });
        }
    });
    Frame {
        rgb,
        depth,
        k: [cam.fx, cam.fy, cam.cx, cam.cy],
        pose: cam.pose(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_seed_dependent() {
        let cfg = SynthConfig {
            width: 40,
            height: 32,
            sources: 2,
            supersample: 2,
        };
        let a = generate(&cfg, 7);
        let b = generate(&cfg, 7);
        let c = generate(&cfg, 8);
        assert_eq!(a, b);
        assert_ne!(a.frames[0].rgb, c.frames[0].rgb);
        assert_eq!(a.frames.len(), 3);
    }

    /// Depth is consistent across views: every reference depth is finite and
    /// positive, and a reference point reprojected into a source view (where it
    /// lands on a pixel centre) agrees with that view's own depth map, occlusions
    /// aside.
    #[test]
    fn depth_is_consistent_across_views() {
        let cfg = SynthConfig {
            width: 64,
            height: 48,
            sources: 1,
            supersample: 1,
        };
        let s = generate(&cfg, 3);
        let (r, s1) = (&s.frames[0], &s.frames[1]);
        assert!(r.depth.iter().all(|d| d.is_finite() && *d > 0.0));
        let inv = |p: &[[f64; 4]; 4]| {
            // camera-to-world -> world-to-camera
            let rt: M3 = [
                [p[0][0], p[1][0], p[2][0]],
                [p[0][1], p[1][1], p[2][1]],
                [p[0][2], p[1][2], p[2][2]],
            ];
            let t = [p[0][3], p[1][3], p[2][3]];
            (rt, scale(mv(&rt, t), -1.0))
        };
        let (r1, t1) = inv(&s1.pose);
        let (mut agree, mut checked) = (0, 0);
        for y in 0..cfg.height {
            for x in 0..cfg.width {
                let d = r.depth[y * cfg.width + x] as f64;
                let cam = [
                    (x as f64 - r.k[2]) / r.k[0] * d,
                    (y as f64 - r.k[3]) / r.k[1] * d,
                    d,
                ];
                let wpt = add(
                    mv(
                        &[
                            [r.pose[0][0], r.pose[0][1], r.pose[0][2]],
                            [r.pose[1][0], r.pose[1][1], r.pose[1][2]],
                            [r.pose[2][0], r.pose[2][1], r.pose[2][2]],
                        ],
                        cam,
                    ),
                    [r.pose[0][3], r.pose[1][3], r.pose[2][3]],
                );
                let q = add(mv(&r1, wpt), t1);
                let (u, v) = (
                    s1.k[0] * q[0] / q[2] + s1.k[2],
                    s1.k[1] * q[1] / q[2] + s1.k[3],
                );
                let (ui, vi) = (u.round(), v.round());
                if q[2] <= 0.0
                    || ui < 0.0
                    || vi < 0.0
                    || ui >= cfg.width as f64
                    || vi >= cfg.height as f64
                    || (u - ui).abs() > 0.05
                    || (v - vi).abs() > 0.05
                {
                    continue;
                }
                checked += 1;
                let ds = s1.depth[vi as usize * cfg.width + ui as usize] as f64;
                if (ds - q[2]).abs() / q[2] < 2e-3 {
                    agree += 1;
                }
            }
        }
        // Occlusions make a few disagree; most pixels that land on a pixel centre agree.
        assert!(checked > 20, "only {checked} checked");
        assert!(agree * 10 >= checked * 8, "{agree} of {checked} agree");
    }
}
