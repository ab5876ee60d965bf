//! Intrinsics, poses and the one resolution-scaling rule.

use crate::error::Error;
use heapless::Vec;

/// Largest number of source views any call accepts (the `paper` spec uses 4).
pub const MAX_SOURCE_VIEWS: usize = 4;

/// Maps a pixel coordinate to a grid downscaled by `s` (`s = 8` for 1/8 resolution),
/// for pixel centres at integers: `x_low = (x + 0.5) / s - 0.5`.
///
/// This is the only place the rule is written; intrinsics scaling, pyramid-level
/// lookups and upsampling all call it (or [`unscale_coord`], its inverse).
#[inline]
pub fn scale_coord(x: f32, s: f32) -> f32 {
    (x + 0.5) / s - 0.5
}

/// Inverse of [`scale_coord`]: `x = (x_low + 0.5) * s - 0.5`.
#[inline]
pub fn unscale_coord(x_low: f32, s: f32) -> f32 {
    (x_low + 0.5) * s - 0.5
}

/// Pinhole intrinsics in pixels: `u = fx * X / Z + cx`, `v = fy * Y / Z + cy`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (pixel-centre convention of [`scale_coord`]).
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

impl Intrinsics {
    /// Builds intrinsics and checks them (see [`Intrinsics::validate`]).
    pub fn new(fx: f32, fy: f32, cx: f32, cy: f32) -> Result<Self, Error> {
        let k = Intrinsics { fx, fy, cx, cy };
        k.validate(0)?;
        Ok(k)
    }

    /// `Ok` when `fx`, `fy` are finite and positive and `cx`, `cy` finite;
    /// otherwise [`Error::BadIntrinsics`] naming `view`.
    pub fn validate(&self, view: usize) -> Result<(), Error> {
        let ok = self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite();
        if ok {
            Ok(())
        } else {
            Err(Error::BadIntrinsics { view })
        }
    }

    /// The intrinsics of the same camera on a grid downscaled by `s`
    /// (`fx / s`, `fy / s`, principal point through [`scale_coord`]).
    pub fn scaled(&self, s: f32) -> Intrinsics {
        Intrinsics {
            fx: self.fx / s,
            fy: self.fy / s,
            cx: scale_coord(self.cx, s),
            cy: scale_coord(self.cy, s),
        }
    }

    /// Ray through pixel `(x, y)` with `z = 1`: `K^-1 (x, y, 1)`.
    #[inline]
    pub fn unproject(&self, x: f32, y: f32) -> [f32; 3] {
        [(x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0]
    }

    /// Pixel of camera-frame point `p`, or `None` unless `p.z > MIN_Z`.
    #[inline]
    pub fn project(&self, p: [f32; 3]) -> Option<[f32; 2]> {
        if p[2] > super::MIN_Z {
            Some([
                self.fx * (p[0] / p[2]) + self.cx,
                self.fy * (p[1] / p[2]) + self.cy,
            ])
        } else {
            None
        }
    }
}

/// A camera-to-world rigid transform: `X_world = r * X_cam + t` (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation, row-major.
    pub r: [[f32; 3]; 3],
    /// Translation (camera centre in world coordinates), metres.
    pub t: [f32; 3],
}

/// Tolerance on every entry of `R^T R - I` and on `det R - 1` for a pose to be
/// accepted. Published poses are printed with 6-7 digits: the TUM RGB-D poses of
/// DeMoN's test pairs and the 7-Scenes poses are orthonormal only to 5e-4.
pub const ROTATION_TOL: f64 = 1e-3;

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [0.0; 3],
    };

    /// Reads a row-major 4x4 camera-to-world matrix (as in ScanNet's pose files) and
    /// checks it: all entries finite, last row `(0, 0, 0, 1)`, rotation orthonormal
    /// with determinant +1 (to 1e-3). `view` names the view in the error.
    pub fn from_matrix(m: &[[f32; 4]; 4], view: usize) -> Result<Pose, Error> {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::BadPose {
                view,
                what: "non-finite entry",
            });
        }
        if m[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::BadPose {
                view,
                what: "last row is not (0, 0, 0, 1)",
            });
        }
        let pose = Pose {
            r: [
                [m[0][0], m[0][1], m[0][2]],
                [m[1][0], m[1][1], m[1][2]],
                [m[2][0], m[2][1], m[2][2]],
            ],
            t: [m[0][3], m[1][3], m[2][3]],
        };
        pose.validate(view)?;
        Ok(pose)
    }

    /// Checks finiteness and that `r` is a rotation (see [`Pose::from_matrix`]).
    pub fn validate(&self, view: usize) -> Result<(), Error> {
        if self
            .r
            .iter()
            .flatten()
            .chain(self.t.iter())
            .any(|v| !v.is_finite())
        {
            return Err(Error::BadPose {
                view,
                what: "non-finite entry",
            });
        }
        let r = to_f64(&self.r);
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (dot - want).abs() > ROTATION_TOL {
                    return Err(Error::BadPose {
                        view,
                        what: "rotation is not orthonormal",
                    });
                }
            }
        }
        if (det3(&r) - 1.0).abs() > ROTATION_TOL {
            return Err(Error::BadPose {
                view,
                what: "rotation has determinant != +1",
            });
        }
        Ok(())
    }

    /// Relative pose taking reference-camera points to this (source) camera:
    /// `T_self^-1 * T_ref`. Composed in f64 so that large world translations do not
    /// cost precision.
    pub fn relative_from(&self, reference: &Pose) -> RelativePose {
        let rk = to_f64(&self.r);
        let rr = to_f64(&reference.r);
        let dt = [
            reference.t[0] as f64 - self.t[0] as f64,
            reference.t[1] as f64 - self.t[1] as f64,
            reference.t[2] as f64 - self.t[2] as f64,
        ];
        let mut r = [[0.0f32; 3]; 3];
        let mut t = [0.0f32; 3];
        for i in 0..3 {
            for j in 0..3 {
                // (R_k^T R_ref)_ij = sum_k R_k[k][i] R_ref[k][j]
                r[i][j] = (0..3).map(|k| rk[k][i] * rr[k][j]).sum::<f64>() as f32;
            }
            t[i] = (0..3).map(|k| rk[k][i] * dt[k]).sum::<f64>() as f32;
        }
        RelativePose { r, t }
    }
}

fn to_f64(r: &[[f32; 3]; 3]) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = r[i][j] as f64;
        }
    }
    o
}

fn det3(r: &[[f64; 3]; 3]) -> f64 {
    r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
}

/// Rigid transform from the reference camera frame to a source camera frame:
/// `X_k = r * X_ref + t` (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativePose {
    /// Rotation, row-major.
    pub r: [[f32; 3]; 3],
    /// Translation, metres.
    pub t: [f32; 3],
}

impl RelativePose {
    /// `r * v`.
    #[inline]
    pub fn rotate(&self, v: [f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        ]
    }

    /// `r * p + t`.
    #[inline]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = self.rotate(p);
        [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]]
    }
}

/// One source view as the kernels need it: its intrinsics and the relative pose
/// from the reference camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourceView {
    /// Source intrinsics (at the resolution the caller works in).
    pub k: Intrinsics,
    /// Reference-to-source transform.
    pub rel: RelativePose,
}

/// The reference camera and 1..=[`MAX_SOURCE_VIEWS`] source views, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct Cameras {
    /// Reference intrinsics.
    pub k_ref: Intrinsics,
    /// Source views, in input order.
    pub sources: Vec<SourceView, MAX_SOURCE_VIEWS>,
}

impl Cameras {
    /// Validates every camera (view 0 is the reference, view k source k) and
    /// computes the relative poses.
    pub fn new(
        k_ref: Intrinsics,
        pose_ref: &Pose,
        sources: &[(Intrinsics, Pose)],
    ) -> Result<Self, Error> {
        if sources.is_empty() || sources.len() > MAX_SOURCE_VIEWS {
            return Err(Error::ViewCount {
                got: sources.len(),
                min: 1,
                max: MAX_SOURCE_VIEWS,
            });
        }
        k_ref.validate(0)?;
        pose_ref.validate(0)?;
        let mut out = Vec::new();
        for (i, (k, pose)) in sources.iter().enumerate() {
            k.validate(i + 1)?;
            pose.validate(i + 1)?;
            let view = SourceView {
                k: *k,
                rel: pose.relative_from(pose_ref),
            };
            out.push(view).map_err(|_| Error::ViewCount {
                got: sources.len(),
                min: 1,
                max: MAX_SOURCE_VIEWS,
            })?;
        }
        Ok(Cameras {
            k_ref,
            sources: out,
        })
    }

    /// The same cameras on a grid downscaled by `s` (poses unchanged).
    pub fn scaled(&self, s: f32) -> Cameras {
        let mut c = self.clone();
        c.k_ref = c.k_ref.scaled(s);
        for v in c.sources.iter_mut() {
            v.k = v.k.scaled(s);
        }
        c
    }
}
