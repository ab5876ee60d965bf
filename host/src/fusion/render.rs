//! Software z-buffer rasteriser for [`Mesh`] previews, returning RGB8 HWC bytes.
//!
//! Shading is two-sided Lambert with the light at the camera: a triangle with unit normal `n`
//! whose centroid is seen along unit direction `d` gets intensity
//! `AMBIENT + (1 - AMBIENT) * |n . d|`, multiplied by the perspective-correct interpolated
//! vertex colour (or [`MESH_GREY`]). Triangles with a vertex closer than [`NEAR_CLIP`] to the
//! camera plane are skipped rather than clipped. A mesh without triangles is drawn as
//! one-pixel unshaded points.

use super::mesh::{cross, dot, norm, sub, Mesh};
use super::{check_intrinsics, check_pose, invert_rigid, transform_point, Pose};
use anyhow::{bail, Context, Result};

/// Background colour (neutral dark grey).
pub const BACKGROUND: [u8; 3] = [48, 48, 48];
/// Surface colour when the mesh has no colours or colours are ignored.
pub const MESH_GREY: [u8; 3] = [190, 190, 190];
/// Ambient share of the shading.
pub const AMBIENT: f64 = 0.25;
/// Triangles with any vertex at camera z below this (metres) are not drawn.
pub const NEAR_CLIP: f64 = 1e-3;
/// Yaw and downward pitch (degrees) of the automatic viewpoint, and its field of view.
pub const AUTO_YAW_DEG: f64 = 30.0;
pub const AUTO_PITCH_DEG: f64 = 30.0;
pub const AUTO_FOV_DEG: f64 = 60.0;

/// A pinhole camera in the project conventions: `k = [fx, fy, cx, cy]` pixels, pixel centres at
/// integer coordinates, `pose` camera-to-world with the camera looking along +z, y down.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub k: [f64; 4],
    pub pose: Pose,
}

/// Automatic viewpoint for an image of `width x height`: looks at the bounding-box centre
/// along `(sin(yaw) cos(pitch), sin(pitch), cos(yaw) cos(pitch))` (yaw = pitch = 30 deg), i.e.
/// from the -z side (in front, where a first camera at the origin looking along +z would be),
/// above (-y, as y is down) and to the left (-x). Square pixels with a 60 deg field of view
/// across the smaller image side; the distance is 1.05 * r / sin(30 deg) so the bounding
/// sphere (radius r = half the box diagonal) fits. Errors if no vertex is finite.
pub fn auto_camera(mesh: &Mesh, width: usize, height: usize) -> Result<Camera> {
    let finite = mesh
        .vertices
        .iter()
        .filter(|v| v.iter().all(|c| c.is_finite()));
    let (mut low, mut high) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for vertex in finite {
        for axis in 0..3 {
            low[axis] = low[axis].min(f64::from(vertex[axis]));
            high[axis] = high[axis].max(f64::from(vertex[axis]));
        }
    }
    if low[0] > high[0] {
        bail!("cannot choose a viewpoint: mesh has no finite vertices");
    }
    let centre = [0, 1, 2].map(|a| 0.5 * (low[a] + high[a]));
    let radius = (0.5 * norm(sub(high, low))).max(1e-6);
    let half_fov = (0.5 * AUTO_FOV_DEG).to_radians();
    let distance = 1.05 * radius / half_fov.sin();
    let (yaw, pitch) = (AUTO_YAW_DEG.to_radians(), AUTO_PITCH_DEG.to_radians());
    let forward = [
        yaw.sin() * pitch.cos(),
        pitch.sin(),
        yaw.cos() * pitch.cos(),
    ];
    let right = cross([0.0, 1.0, 0.0], forward);
    let right = right.map(|r| r / norm(right));
    let down = cross(forward, right);
    let mut pose = [[0.0; 4]; 4];
    for row in 0..3 {
        pose[row] = [
            right[row],
            down[row],
            forward[row],
            centre[row] - distance * forward[row],
        ];
    }
    pose[3][3] = 1.0;
    let focal = 0.5 * width.min(height) as f64 / half_fov.tan();
    let k = [
        focal,
        focal,
        0.5 * (width as f64 - 1.0),
        0.5 * (height as f64 - 1.0),
    ];
    Ok(Camera { k, pose })
}

/// Colour and inverse-depth buffers.
struct Target {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    inverse_depth: Vec<f64>,
}

impl Target {
    /// Writes `colour` at pixel `index` if `inverse_depth` is nearer than what is there.
    fn plot(&mut self, index: usize, inverse_depth: f64, colour: [f64; 3]) {
        if inverse_depth > self.inverse_depth[index] {
            self.inverse_depth[index] = inverse_depth;
            let rgb = colour.map(|c| c.round().clamp(0.0, 255.0) as u8);
            self.rgb[3 * index..3 * index + 3].copy_from_slice(&rgb);
        }
    }
}

/// Renders `mesh` into `width x height` RGB8 HWC bytes from `view` (or [`auto_camera`]),
/// using vertex colours when the mesh has one per vertex.
pub fn render(mesh: &Mesh, width: usize, height: usize, view: Option<Camera>) -> Result<Vec<u8>> {
    render_with(mesh, width, height, view, true)
}

/// Like [`render`] but with every surface [`MESH_GREY`], ignoring vertex colours.
pub fn render_grey(
    mesh: &Mesh,
    width: usize,
    height: usize,
    view: Option<Camera>,
) -> Result<Vec<u8>> {
    render_with(mesh, width, height, view, false)
}

fn render_with(
    mesh: &Mesh,
    width: usize,
    height: usize,
    view: Option<Camera>,
    use_colours: bool,
) -> Result<Vec<u8>> {
    let pixels = width.checked_mul(height).filter(|&n| n > 0 && n <= 1 << 28);
    let pixels =
        pixels.with_context(|| format!("render size {width}x{height} is empty or too large"))?;
    mesh.validate()?;
    let mut target = Target {
        width,
        height,
        rgb: BACKGROUND.repeat(pixels),
        inverse_depth: vec![0.0; pixels],
    };
    if mesh.vertices.is_empty() {
        return Ok(target.rgb);
    }
    let camera = match view {
        Some(camera) => camera,
        None => auto_camera(mesh, width, height)?,
    };
    check_intrinsics(&camera.k)?;
    check_pose(&camera.pose)?;
    let world_to_camera = invert_rigid(&camera.pose);
    let points: Vec<[f64; 3]> = mesh
        .vertices
        .iter()
        .map(|v| transform_point(&world_to_camera, v.map(f64::from)))
        .collect();
    let colours: Vec<[f64; 3]> = if use_colours && mesh.colours.len() == mesh.vertices.len() {
        mesh.colours.iter().map(|c| c.map(f64::from)).collect()
    } else {
        vec![MESH_GREY.map(f64::from); mesh.vertices.len()]
    };
    let project = |p: [f64; 3]| {
        [
            camera.k[0] * p[0] / p[2] + camera.k[2],
            camera.k[1] * p[1] / p[2] + camera.k[3],
            p[2],
        ]
    };
    if mesh.triangles.is_empty() {
        for (point, colour) in points.iter().zip(&colours) {
            let [u, v, z] = project(*point);
            let (u, v) = (u.round(), v.round());
            if z > NEAR_CLIP && u >= 0.0 && v >= 0.0 && u < width as f64 && v < height as f64 {
                target.plot(v as usize * width + u as usize, 1.0 / z, *colour);
            }
        }
        return Ok(target.rgb);
    }
    for triangle in &mesh.triangles {
        let corners = triangle.map(|i| points[i as usize]);
        if corners.iter().flatten().any(|c| !c.is_finite())
            || corners.iter().any(|c| c[2] <= NEAR_CLIP)
        {
            continue;
        }
        let normal = cross(sub(corners[1], corners[0]), sub(corners[2], corners[0]));
        let centroid = [0, 1, 2].map(|a| (corners[0][a] + corners[1][a] + corners[2][a]) / 3.0);
        let lambert = dot(normal, centroid).abs() / (norm(normal) * norm(centroid));
        if !lambert.is_finite() {
            continue;
        }
        let shade = AMBIENT + (1.0 - AMBIENT) * lambert;
        let shaded = triangle.map(|i| colours[i as usize].map(|c| c * shade));
        rasterise(&mut target, corners.map(project), shaded);
    }
    Ok(target.rgb)
}

/// Twice the signed area of the 2D triangle (a, b, p).
fn edge(a: [f64; 3], b: [f64; 3], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Fills the pixels whose centres lie inside the projected triangle `[u, v, z]` x 3, with
/// perspective-correct colour interpolation and an inverse-depth test.
fn rasterise(target: &mut Target, projected: [[f64; 3]; 3], colours: [[f64; 3]; 3]) {
    let [a, b, c] = projected;
    let area = edge(a, b, [c[0], c[1]]);
    if area.abs() < 1e-12 {
        return;
    }
    let range = |axis: usize, size: usize| {
        let low = a[axis].min(b[axis]).min(c[axis]).floor().max(0.0);
        let high = a[axis]
            .max(b[axis])
            .max(c[axis])
            .ceil()
            .min(size as f64 - 1.0);
        (low as usize, high as usize, low <= high)
    };
    let ((u_low, u_high, u_ok), (v_low, v_high, v_ok)) =
        (range(0, target.width), range(1, target.height));
    if !(u_ok && v_ok) {
        return;
    }
    for v in v_low..=v_high {
        for u in u_low..=u_high {
            let pixel = [u as f64, v as f64];
            let weights = [
                edge(b, c, pixel) / area,
                edge(c, a, pixel) / area,
                edge(a, b, pixel) / area,
            ];
            if weights.iter().any(|w| *w < 0.0) {
                continue;
            }
            let over_z = [weights[0] / a[2], weights[1] / b[2], weights[2] / c[2]];
            let inverse_depth = over_z.iter().sum::<f64>();
            let colour = [0, 1, 2]
                .map(|ch| (0..3).map(|i| over_z[i] * colours[i][ch]).sum::<f64>() / inverse_depth);
            target.plot(v * target.width + u, inverse_depth, colour);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: Pose = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    const CAMERA: Camera = Camera {
        k: [100.0, 100.0, 50.0, 50.0],
        pose: IDENTITY,
    };

    fn pixel(image: &[u8], u: usize, v: usize) -> [u8; 3] {
        let index = 3 * (v * 100 + u);
        [image[index], image[index + 1], image[index + 2]]
    }

    /// Triangle at depth z projecting to pixels (25,25), (75,25), (50,75) for z = 2.
    fn triangle(z: f32, colour: [u8; 3], offset: u32) -> Mesh {
        let scale = z / 2.0;
        Mesh {
            vertices: vec![
                [-0.5 * scale, -0.5 * scale, z],
                [0.5 * scale, -0.5 * scale, z],
                [0.0, 0.5 * scale, z],
            ],
            colours: vec![colour; 3],
            triangles: vec![[offset, offset + 1, offset + 2]],
        }
    }

    fn merge(first: Mesh, second: Mesh) -> Mesh {
        Mesh {
            vertices: [first.vertices, second.vertices].concat(),
            colours: [first.colours, second.colours].concat(),
            triangles: [first.triangles, second.triangles].concat(),
        }
    }

    #[test]
    fn facing_triangle_covers_its_pixels() {
        let image = render(&triangle(2.0, [255, 0, 0], 0), 100, 100, Some(CAMERA)).unwrap();
        // Facing the camera, n . d at the centroid (0, -1/6, 2) is 2/sqrt(4 + 1/36) = 0.9965,
        // so shade = 0.25 + 0.75 * 0.9965 = 0.9974 and red = 255 * 0.9974 = 254.3 -> 254.
        assert_eq!(pixel(&image, 50, 40), [254, 0, 0]);
        for (u, v) in [(10, 10), (50, 80), (30, 60), (90, 50)] {
            assert_eq!(
                pixel(&image, u, v),
                BACKGROUND,
                "pixel ({u},{v}) should be background"
            );
        }
        let grey = render_grey(&triangle(2.0, [255, 0, 0], 0), 100, 100, Some(CAMERA)).unwrap();
        assert_eq!(
            pixel(&grey, 50, 40),
            [190; 3],
            "190 * 0.9974 = 189.51 rounds to 190"
        );
    }

    #[test]
    fn z_buffer_keeps_the_nearer_triangle() {
        // Both triangles cover the same pixels; drawn in either order the near (red) one wins.
        let near_first = merge(triangle(2.0, [255, 0, 0], 0), triangle(3.0, [0, 255, 0], 3));
        let far_first = merge(triangle(3.0, [0, 255, 0], 0), triangle(2.0, [255, 0, 0], 3));
        for mesh in [near_first, far_first] {
            let image = render(&mesh, 100, 100, Some(CAMERA)).unwrap();
            assert_eq!(pixel(&image, 50, 40), [254, 0, 0]);
        }
    }

    #[test]
    fn automatic_view_frames_the_mesh_and_bad_input_errors() {
        let mesh = triangle(2.0, [0, 0, 255], 0);
        let image = render(&mesh, 100, 100, None).unwrap();
        let covered = image.chunks(3).filter(|rgb| *rgb != BACKGROUND).count();
        // The bounding sphere fits the view, so the triangle is whole, visible and not tiny.
        assert!(covered > 300, "{covered} pixels covered");
        assert_eq!(pixel(&image, 0, 0), BACKGROUND);
        assert!(render(&mesh, 0, 10, None).is_err());
        let broken = Mesh {
            triangles: vec![[0, 1, 7]],
            ..mesh
        };
        assert!(render(&broken, 10, 10, None).is_err());
        let background = render(&Mesh::default(), 4, 3, None).unwrap();
        assert_eq!(background, BACKGROUND.repeat(12));
    }
}
