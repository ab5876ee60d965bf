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

use crate::rng::{hash3, Rng};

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

type V3 = [f64; 3];
type M3 = [[f64; 3]; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: V3) -> V3 {
    scale(a, 1.0 / dot(a, a).sqrt())
}
fn mv(m: &M3, v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}
fn mtv(m: &M3, v: V3) -> V3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}
fn mm(a: &M3, b: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

/// Rotation about unit `axis` by `angle` radians (Rodrigues).
pub fn axis_angle(axis: V3, angle: f64) -> M3 {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

#[derive(Clone, Copy, Debug)]
enum Pattern {
    Noise { freq: f64 },
    Stripes { freq: f64, angle: f64 },
    Checker { freq: f64 },
    Solid,
}

#[derive(Clone, Copy, Debug)]
struct Material {
    pattern: Pattern,
    c1: V3,
    c2: V3,
    seed: u64,
    photo: Option<PhotoMap>,
}

/// A photograph of the bank mapped onto a surface: `size` metres per repeat.
#[derive(Clone, Copy, Debug)]
struct PhotoMap {
    index: usize,
    size: f64,
    offset: [f64; 2],
}

/// Photographs to texture synthetic surfaces with, 8-bit sRGB.
pub struct TextureBank {
    photos: Vec<(usize, usize, Vec<u8>)>,
    /// sRGB byte -> linear (the renderer's light is linear; images get gamma 2.2).
    to_linear: [f64; 256],
}

impl TextureBank {
    /// Decodes `paths` (PNG / JPEG), each box-filtered down by an integer factor
    /// until its longer side is at most `max_side` pixels.
    pub fn from_images(paths: &[std::path::PathBuf], max_side: usize) -> anyhow::Result<Self> {
        use anyhow::Context;
        let mut photos = Vec::with_capacity(paths.len());
        for p in paths {
            let img = image::open(p)
                .with_context(|| format!("cannot read texture {}", p.display()))?
                .to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let f = w.max(h).div_ceil(max_side.max(1)).max(1);
            let (sw, sh) = (w / f, h / f);
            anyhow::ensure!(sw >= 2 && sh >= 2, "texture {} is too small", p.display());
            let raw = img.into_raw();
            let mut out = vec![0u8; sw * sh * 3];
            for y in 0..sh {
                for x in 0..sw {
                    for c in 0..3 {
                        let mut acc = 0u32;
                        for dy in 0..f {
                            for dx in 0..f {
                                acc += u32::from(raw[((y * f + dy) * w + x * f + dx) * 3 + c]);
                            }
                        }
                        out[(y * sw + x) * 3 + c] = (acc / (f * f) as u32) as u8;
                    }
                }
            }
            photos.push((sw, sh, out));
        }
        let mut to_linear = [0.0; 256];
        for (i, v) in to_linear.iter_mut().enumerate() {
            *v = (i as f64 / 255.0).powf(2.2);
        }
        Ok(TextureBank { photos, to_linear })
    }

    /// Number of photographs.
    pub fn len(&self) -> usize {
        self.photos.len()
    }

    /// Whether the bank holds none.
    pub fn is_empty(&self) -> bool {
        self.photos.is_empty()
    }

    /// Linear RGB of photo `map` at surface coordinates `(u, v)` metres, bilinear,
    /// tiled.
    fn sample(&self, map: &PhotoMap, u: f64, v: f64) -> V3 {
        let (w, h, rgb) = &self.photos[map.index % self.photos.len()];
        let x = ((u / map.size + map.offset[0]).rem_euclid(1.0)) * *w as f64 - 0.5;
        let y = ((v / map.size + map.offset[1]).rem_euclid(1.0)) * *h as f64 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wrap = |i: f64, n: usize| (i as i64).rem_euclid(n as i64) as usize;
        let mut out = [0.0; 3];
        for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
            for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
                let i = (wrap(y0 + dy, *h) * w + wrap(x0 + dx, *w)) * 3;
                for c in 0..3 {
                    out[c] += wx * wy * self.to_linear[rgb[i + c] as usize];
                }
            }
        }
        out
    }
}

/// Stream of the photo-texture draws (independent of the scene's own draws).
const PHOTO_STREAM: u64 = 0x0F07_0000;

impl Material {
    fn random(rng: &mut Rng) -> Self {
        let pattern = match rng.below(4) {
            0 => Pattern::Noise {
                freq: rng.range(1.5, 8.0),
            },
            1 => Pattern::Stripes {
                freq: rng.range(2.0, 10.0),
                angle: rng.range(0.0, std::f64::consts::PI),
            },
            2 => Pattern::Checker {
                freq: rng.range(2.0, 8.0),
            },
            _ => Pattern::Solid,
        };
        let mut colour = || {
            [
                rng.range(0.05, 0.95),
                rng.range(0.05, 0.95),
                rng.range(0.05, 0.95),
            ]
        };
        Material {
            pattern,
            c1: colour(),
            c2: colour(),
            seed: rng.next_u64(),
            photo: None,
        }
    }

    /// Albedo at surface coordinates `(u, v)` in metres.
    fn albedo(&self, u: f64, v: f64) -> V3 {
        let t = match self.pattern {
            Pattern::Noise { freq } => fbm(u * freq, v * freq, self.seed, 4),
            Pattern::Stripes { freq, angle } => {
                let s =
                    (2.0 * std::f64::consts::PI * freq * (u * angle.cos() + v * angle.sin())).sin();
                (0.5 + 2.0 * s).clamp(0.0, 1.0)
            }
            Pattern::Checker { freq } => {
                (((u * freq).floor() + (v * freq).floor()) as i64).rem_euclid(2) as f64
            }
            Pattern::Solid => 0.0,
        };
        // Fine grain everywhere, so even solid surfaces have texture to match.
        let grain = 0.25 * (fbm(u * 30.0, v * 30.0, self.seed ^ 0x5EED, 2) - 0.5);
        let mix = |a: f64, b: f64| (a + (b - a) * t + grain).clamp(0.0, 1.0);
        [
            mix(self.c1[0], self.c2[0]),
            mix(self.c1[1], self.c2[1]),
            mix(self.c1[2], self.c2[2]),
        ]
    }
}

/// Value noise on the integer lattice with smoothstep interpolation, in `[0, 1)`.
fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i64, yf as i64);
    let (tx, ty) = (x - xf, y - yf);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = hash3(xi, yi, seed);
    let b = hash3(xi + 1, yi, seed);
    let c = hash3(xi, yi + 1, seed);
    let d = hash3(xi + 1, yi + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal sum of `octaves` value-noise octaves, normalised to `[0, 1)`.
fn fbm(x: f64, y: f64, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut total, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * f, y * f, seed.wrapping_add(o as u64));
        total += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / total
}

#[derive(Clone, Copy, Debug)]
enum Shape {
    /// Oriented box: centre, rotation (local to world), half extents.
    Cuboid {
        c: V3,
        r: M3,
        half: V3,
    },
    Sphere {
        c: V3,
        radius: f64,
    },
    /// Rectangle: centre, unit axes, half sizes.
    Rect {
        c: V3,
        e1: V3,
        e2: V3,
        a1: f64,
        a2: f64,
    },
}

#[derive(Clone, Copy, Debug)]
struct Hit {
    t: f64,
    normal: V3,
    u: f64,
    v: f64,
    material: usize,
}

struct World<'a> {
    bank: Option<&'a TextureBank>,
    room_min: V3,
    room_max: V3,
    /// One material per room face: -x, +x, -y (ceiling), +y (floor), -z, +z.
    room_materials: [usize; 6],
    objects: Vec<(Shape, usize)>,
    materials: Vec<Material>,
    light: V3,
    ambient: f64,
}

/// Smallest ray parameter accepted (metres along a z-normalised ray).
const T_MIN: f64 = 1e-6;

impl World<'_> {
    fn hit(&self, o: V3, d: V3) -> Option<Hit> {
        let mut best = self.hit_room(o, d);
        for &(shape, material) in &self.objects {
            if let Some(h) = hit_shape(shape, material, o, d) {
                if best.is_none_or(|b| h.t < b.t) {
                    best = Some(h);
                }
            }
        }
        best
    }

    fn hit_room(&self, o: V3, d: V3) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for axis in 0..3 {
            if d[axis].abs() < 1e-12 {
                continue;
            }
            let (bound, face) = if d[axis] > 0.0 {
                (self.room_max[axis], 2 * axis + 1)
            } else {
                (self.room_min[axis], 2 * axis)
            };
            let t = (bound - o[axis]) / d[axis];
            if t > T_MIN && best.is_none_or(|b| t < b.t) {
                let p = add(o, scale(d, t));
                let mut normal = [0.0; 3];
                normal[axis] = -d[axis].signum();
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                best = Some(Hit {
                    t,
                    normal,
                    u: p[a],
                    v: p[b],
                    material: self.room_materials[face],
                });
            }
        }
        best
    }

    fn shade(&self, o: V3, d: V3, gain: f64) -> (V3, f64) {
        match self.hit(o, d) {
            Some(h) => {
                let m = &self.materials[h.material];
                let albedo = match (m.photo, self.bank) {
                    (Some(p), Some(bank)) => bank.sample(&p, h.u, h.v),
                    _ => m.albedo(h.u, h.v),
                };
                // Two-sided Lambert: light the side facing the camera.
                let n = if dot(h.normal, d) > 0.0 {
                    scale(h.normal, -1.0)
                } else {
                    h.normal
                };
                let lambert = dot(n, self.light).max(0.0);
                let l = gain * (self.ambient + (1.0 - self.ambient) * lambert);
                (scale(albedo, l), h.t)
            }
            None => ([0.0; 3], f64::INFINITY),
        }
    }
}

fn hit_shape(shape: Shape, material: usize, o: V3, d: V3) -> Option<Hit> {
    match shape {
        Shape::Sphere { c, radius } => {
            let oc = sub(o, c);
            let a = dot(d, d);
            let b = 2.0 * dot(d, oc);
            let cc = dot(oc, oc) - radius * radius;
            let disc = b * b - 4.0 * a * cc;
            if disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            let t0 = (-b - sq) / (2.0 * a);
            let t1 = (-b + sq) / (2.0 * a);
            let t = if t0 > T_MIN {
                t0
            } else if t1 > T_MIN {
                t1
            } else {
                return None;
            };
            let n = scale(sub(add(o, scale(d, t)), c), 1.0 / radius);
            Some(Hit {
                t,
                normal: n,
                u: n[2].atan2(n[0]) * radius,
                v: n[1].clamp(-1.0, 1.0).asin() * radius,
                material,
            })
        }
        Shape::Rect { c, e1, e2, a1, a2 } => {
            let n = cross(e1, e2);
            let dn = dot(d, n);
            if dn.abs() < 1e-12 {
                return None;
            }
            let t = dot(sub(c, o), n) / dn;
            if t <= T_MIN {
                return None;
            }
            let q = sub(add(o, scale(d, t)), c);
            let (u, v) = (dot(q, e1), dot(q, e2));
            if u.abs() > a1 || v.abs() > a2 {
                return None;
            }
            Some(Hit {
                t,
                normal: n,
                u,
                v,
                material,
            })
        }
        Shape::Cuboid { c, r, half } => {
            let lo = mtv(&r, sub(o, c));
            let ld = mtv(&r, d);
            let (mut tmin, mut tmax) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut axis_in = 0;
            for i in 0..3 {
                if ld[i].abs() < 1e-12 {
                    if lo[i].abs() > half[i] {
                        return None;
                    }
                    continue;
                }
                let ta = (-half[i] - lo[i]) / ld[i];
                let tb = (half[i] - lo[i]) / ld[i];
                let (t0, t1) = if ta < tb { (ta, tb) } else { (tb, ta) };
                if t0 > tmin {
                    tmin = t0;
                    axis_in = i;
                }
                tmax = tmax.min(t1);
            }
            if tmin > tmax || tmin <= T_MIN {
                return None;
            }
            let mut ln = [0.0; 3];
            ln[axis_in] = -ld[axis_in].signum();
            let p = add(lo, scale(ld, tmin));
            let (a, b) = ((axis_in + 1) % 3, (axis_in + 2) % 3);
            Some(Hit {
                t: tmin,
                normal: mv(&r, ln),
                u: p[a],
                v: p[b],
                material,
            })
        }
    }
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
    fn photo_textures_change_colour_not_geometry() {
        let tmp = tempfile::tempdir().unwrap();
        let photo = tmp.path().join("photo.png");
        image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x ^ y) * 8) as u8])
        })
        .save(&photo)
        .unwrap();
        let bank = TextureBank::from_images(&[photo], 32).unwrap();
        assert_eq!(bank.photos[0].0, 32, "64 px boxed down by 2");
        let cfg = SynthConfig {
            width: 40,
            height: 32,
            sources: 2,
            supersample: 1,
        };
        let plain = generate(&cfg, 9);
        assert_eq!(generate_with(&cfg, 9, None), plain);
        let photo = generate_with(&cfg, 9, Some(&bank));
        for (a, b) in plain.frames.iter().zip(&photo.frames) {
            assert_eq!((&a.depth, a.k, a.pose), (&b.depth, b.k, b.pose));
        }
        assert_ne!(plain.frames[0].rgb, photo.frames[0].rgb);
    }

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
