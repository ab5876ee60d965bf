//! The procedural room as geometry: its shapes, the nearest hit of a ray, and
//! the shading of what the ray hits.

use super::surface::{Material, TextureBank};
use super::vec3::{add, cross, dot, mtv, mv, scale, sub, M3, V3};

#[derive(Clone, Copy, Debug)]
pub(super) enum Shape {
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
pub(super) struct Hit {
    pub(super) t: f64,
    pub(super) normal: V3,
    pub(super) u: f64,
    pub(super) v: f64,
    pub(super) material: usize,
}

pub(super) struct World<'a> {
    pub(super) bank: Option<&'a TextureBank>,
    pub(super) room_min: V3,
    pub(super) room_max: V3,
    /// One material per room face: -x, +x, -y (ceiling), +y (floor), -z, +z.
    pub(super) room_materials: [usize; 6],
    pub(super) objects: Vec<(Shape, usize)>,
    pub(super) materials: Vec<Material>,
    pub(super) light: V3,
    pub(super) ambient: f64,
}

/// Smallest ray parameter accepted (metres along a z-normalised ray).
pub(super) const T_MIN: f64 = 1e-6;

impl World<'_> {
    pub(super) fn hit(&self, o: V3, d: V3) -> Option<Hit> {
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

    pub(super) fn hit_room(&self, o: V3, d: V3) -> Option<Hit> {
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

    pub(super) fn shade(&self, o: V3, d: V3, gain: f64) -> (V3, f64) {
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

pub(super) fn hit_shape(shape: Shape, material: usize, o: V3, d: V3) -> Option<Hit> {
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
