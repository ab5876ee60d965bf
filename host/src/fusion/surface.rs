//! Zero-crossing surface extraction from a [`TsdfVolume`] with naive surface nets.
//!
//! A cell is the cube between voxel centres `g` and `g + [1, 1, 1]` (named by `g`). A cell whose
//! 8 corners are all observed (weight > 0) and do not all have the same sign (inside means
//! `sdf < 0`) gets one vertex at the mean of the zero crossings on its 12 edges; its colour is
//! the mean of the colours linearly interpolated at those crossings. Every voxel edge between
//! two observed voxels of opposite sign is shared by four cells; if all four have vertices they
//! form a quad (two triangles) whose normal points from the negative to the positive side, i.e.
//! out of the surface towards the cameras. Unobserved voxels never contribute, so no surface is
//! made between observed and unobserved space.

use super::mesh::Mesh;
use super::tsdf::{TsdfVolume, Voxel, BLOCK_SIDE, BLOCK_VOXELS};
use std::collections::HashMap;

/// The observed voxel at `index`, if any.
fn observed(volume: &TsdfVolume, index: [i32; 3]) -> Option<Voxel> {
    volume
        .voxel(index)
        .filter(|voxel| voxel.weight > 0.0)
        .copied()
}

fn is_inside(voxel: &Voxel) -> bool {
    voxel.sdf < 0.0
}

/// Surface-nets vertex (world metres) and colour of cell `cell`, if it straddles the surface.
fn cell_vertex(volume: &TsdfVolume, cell: [i32; 3]) -> Option<([f32; 3], [u8; 3])> {
    let mut corners = [Voxel::default(); 8];
    for (bits, corner) in corners.iter_mut().enumerate() {
        let offset = [bits & 1, (bits >> 1) & 1, (bits >> 2) & 1].map(|b| b as i32);
        *corner = observed(volume, [0, 1, 2].map(|a| cell[a] + offset[a]))?;
    }
    let inside = corners.iter().filter(|c| is_inside(c)).count();
    if inside == 0 || inside == 8 {
        return None;
    }
    let (mut position, mut colour, mut crossings) = ([0.0f64; 3], [0.0f64; 3], 0.0);
    for axis_bit in [1usize, 2, 4] {
        for from in (0..8).filter(|bits| bits & axis_bit == 0) {
            let (a, b) = (corners[from], corners[from | axis_bit]);
            if is_inside(&a) == is_inside(&b) {
                continue;
            }
            let t = f64::from(a.sdf / (a.sdf - b.sdf));
            for (axis, value) in position.iter_mut().enumerate() {
                let start = ((from >> axis) & 1) as f64;
                *value += if 1 << axis == axis_bit {
                    start + t
                } else {
                    start
                };
            }
            for (channel, value) in colour.iter_mut().enumerate() {
                *value +=
                    f64::from(a.colour[channel]) * (1.0 - t) + f64::from(b.colour[channel]) * t;
            }
            crossings += 1.0;
        }
    }
    let voxel_size = volume.params().voxel_size;
    let world =
        [0, 1, 2].map(|a| ((f64::from(cell[a]) + position[a] / crossings) * voxel_size) as f32);
    Some((
        world,
        colour.map(|c| (c / crossings).round().clamp(0.0, 255.0) as u8),
    ))
}

/// Global voxel indices of every voxel in the allocated blocks, blocks in sorted key order.
fn voxel_indices(volume: &TsdfVolume) -> impl Iterator<Item = [i32; 3]> {
    let mut keys: Vec<[i32; 3]> = volume.blocks().map(|(key, _)| key).collect();
    keys.sort_unstable();
    keys.into_iter().flat_map(|key| {
        (0..BLOCK_VOXELS).map(move |local| {
            let offset = [local % 8, (local / 8) % 8, local / 64].map(|o| o as i32);
            [0, 1, 2].map(|a| key[a] * BLOCK_SIDE + offset[a])
        })
    })
}

/// Extracts the zero-level surface as a coloured triangle mesh in world metres (empty when
/// nothing straddles the surface). The output is deterministic (blocks visited in sorted order).
pub fn extract_surface(volume: &TsdfVolume) -> Mesh {
    let mut mesh = Mesh::default();
    let mut cell_vertices: HashMap<[i32; 3], u32> = HashMap::new();
    for cell in voxel_indices(volume) {
        if let Some((vertex, colour)) = cell_vertex(volume, cell) {
            cell_vertices.insert(cell, mesh.vertices.len() as u32);
            mesh.vertices.push(vertex);
            mesh.colours.push(colour);
        }
    }
    for start in voxel_indices(volume) {
        let Some(start_voxel) = observed(volume, start) else {
            continue;
        };
        for axis in 0..3 {
            let mut end = start;
            end[axis] += 1;
            let Some(end_voxel) = observed(volume, end) else {
                continue;
            };
            if is_inside(&start_voxel) == is_inside(&end_voxel) {
                continue;
            }
            // The four cells around the edge, counter-clockwise about +axis (right-handed).
            let (first, second) = ((axis + 1) % 3, (axis + 2) % 3);
            let quad = [(-1, -1), (0, -1), (0, 0), (-1, 0)].map(|(step_first, step_second)| {
                let mut cell = start;
                cell[first] += step_first;
                cell[second] += step_second;
                cell_vertices.get(&cell).copied()
            });
            let [Some(a), Some(b), Some(c), Some(d)] = quad else {
                continue;
            };
            if is_inside(&start_voxel) {
                mesh.triangles.extend([[a, b, c], [a, c, d]]);
            } else {
                mesh.triangles.extend([[a, c, b], [a, d, c]]);
            }
        }
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::mesh::{cross, dot, sub};
    use crate::fusion::tsdf::tests::{
        look_at, orbit, params, render_depth, sphere_hit, HEIGHT, K, WIDTH,
    };
    use crate::fusion::tsdf::TsdfParams;
    use crate::fusion::Pose;

    const VOXEL: f64 = 0.02;
    const CENTRE: [f64; 3] = [0.0, 0.0, 2.0];
    const RADIUS: f64 = 0.5;

    fn fuse_sphere(poses: &[Pose]) -> Mesh {
        let mut volume = TsdfVolume::new(params(VOXEL)).unwrap();
        for pose in poses {
            let depth = render_depth(pose, sphere_hit(CENTRE, RADIUS));
            volume
                .integrate(&depth, WIDTH, HEIGHT, K, pose, None)
                .unwrap();
        }
        extract_surface(&volume)
    }

    fn unit_direction(point: [f32; 3]) -> ([f64; 3], f64) {
        let offset = sub(point.map(f64::from), CENTRE);
        let length = dot(offset, offset).sqrt();
        (offset.map(|o| o / length), length)
    }

    /// Area of the sphere seen by some eye at incidence cosine >= `min_cosine` (the cosine
    /// between the outward normal n at p and the direction from p to the eye; 0 = horizon).
    /// Estimated on a 20000-point Fibonacci sphere, relative error ~1e-3.
    fn seen_area(eyes: &[[f64; 3]], min_cosine: f64) -> f64 {
        let samples = 20000;
        let seen = (0..samples)
            .filter(|&i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / samples as f64;
                let angle = i as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
                let normal = [
                    (1.0 - z * z).sqrt() * angle.cos(),
                    (1.0 - z * z).sqrt() * angle.sin(),
                    z,
                ];
                let point = [0, 1, 2].map(|a| CENTRE[a] + RADIUS * normal[a]);
                eyes.iter().any(|eye| {
                    let to_eye = sub(*eye, point);
                    dot(normal, to_eye) >= min_cosine * dot(to_eye, to_eye).sqrt()
                })
            })
            .count();
        seen as f64 / samples as f64 * 4.0 * std::f64::consts::PI * RADIUS * RADIUS
    }

    /// Checks the mesh area against what the cameras saw. Upper bound: the area in front of
    /// some camera's horizon, +5% for the bumpiness of surface-nets facets. Lower bound: the
    /// projective distance is the true distance / cos(incidence) and voxels below
    /// -truncation are skipped, so the observed band inside the surface is truncation * cos
    /// thick; where that is at least a cell diagonal (cos >= sqrt(3) * voxel / truncation)
    /// every straddling cell has 8 observed corners and must be meshed (5% slack for block
    /// edges and the ragged border).
    fn assert_area_plausible(mesh: &Mesh, eyes: &[[f64; 3]]) {
        let (lower, upper) = (seen_area(eyes, 3f64.sqrt() / 3.0), seen_area(eyes, 0.0));
        let area = mesh.area();
        assert!(
            area >= 0.95 * lower && area <= 1.05 * upper,
            "area {area} outside [{lower}, {upper}]"
        );
    }

    #[test]
    fn sphere_vertices_lie_on_the_observed_surface() {
        let poses = orbit(CENTRE, 2.0, &[-40.0, -20.0, 0.0, 20.0, 40.0]);
        let mesh = fuse_sphere(&poses);
        mesh.validate().unwrap();
        assert!(
            mesh.vertices.len() > 1000,
            "{} vertices",
            mesh.vertices.len()
        );
        let eyes: Vec<[f64; 3]> = poses.iter().map(|p| [p[0][3], p[1][3], p[2][3]]).collect();
        for (index, vertex) in mesh.vertices.iter().enumerate() {
            // A surface-nets vertex lies inside a cell that the zero crossing passes through,
            // so it is at most a cell diagonal, sqrt(3) * voxel, from the surface.
            let (normal, length) = unit_direction(*vertex);
            assert!(
                (length - RADIUS).abs() <= 3f64.sqrt() * VOXEL,
                "vertex {index} at {length}"
            );
            // Nothing beyond the horizon of every camera (margin: the same diagonal over r).
            let seen = eyes.iter().any(|eye| {
                let offset = sub(*eye, CENTRE);
                let distance = dot(offset, offset).sqrt();
                dot(normal, offset) / distance >= RADIUS / distance - 3f64.sqrt() * VOXEL / RADIUS
            });
            assert!(seen, "vertex {index} at {vertex:?} was never visible");
        }
        // Quads are oriented from the negative to the positive side, but a quad can fold where
        // its four cell vertices are irregular (ragged border), so allow 0.5% inward triangles.
        let outward = mesh.triangles.iter().filter(|triangle| {
            let [a, b, c] = mesh.corners(triangle).unwrap();
            let centroid = [0, 1, 2].map(|i| (a[i] + b[i] + c[i]) / 3.0);
            dot(cross(sub(b, a), sub(c, a)), sub(centroid, CENTRE)) > 0.0
        });
        let outward_share = outward.count() as f64 / mesh.triangles.len() as f64;
        assert!(
            outward_share > 0.995,
            "{outward_share} of the triangles face out"
        );
        assert_area_plausible(&mesh, &eyes);
    }

    #[test]
    fn single_view_leaves_the_back_empty() {
        let pose = look_at([0.0; 3], CENTRE);
        let mesh = fuse_sphere(&[pose]);
        // From distance 2 the visible cap ends where n_z = -r/d = -0.25, i.e. at world
        // z = 2 - 0.125; allow one cell diagonal. The unobserved back half must stay empty.
        let deepest = mesh
            .vertices
            .iter()
            .map(|v| f64::from(v[2]))
            .fold(0.0, f64::max);
        assert!(
            deepest <= 2.0 - 0.125 + 3f64.sqrt() * VOXEL,
            "vertex at z = {deepest}"
        );
        assert_area_plausible(&mesh, &[[0.0; 3]]);
    }

    #[test]
    fn fronto_parallel_plane_is_exact() {
        // sdf = 1.503 - z is exactly linear in z, so every crossing (only z edges cross) is at
        // z = 1.503 up to f32 rounding (~1e-7 relative); tolerance 1e-4 m << voxel / 2.
        let mut volume = TsdfVolume::new(TsdfParams {
            far: 3.0,
            ..params(VOXEL)
        })
        .unwrap();
        let pose = look_at([0.0; 3], [0.0, 0.0, 1.0]);
        let depth = vec![1.503f32; WIDTH * HEIGHT];
        volume
            .integrate(&depth, WIDTH, HEIGHT, K, &pose, None)
            .unwrap();
        let mesh = extract_surface(&volume);
        // The plane seen by the camera: (160/150 * 1.503) x (120/150 * 1.503) m, i.e. about
        // 1.60 x 1.20 m, 80 x 60 cells; border cells whose corners leave the frustum are missing.
        assert!(
            mesh.vertices.len() > 70 * 50,
            "{} vertices",
            mesh.vertices.len()
        );
        assert!(mesh.vertices.iter().all(|v| (v[2] - 1.503).abs() < 1e-4));
        assert!(
            (mesh.area() - 1.603 * 1.202).abs() < 0.2,
            "area {}",
            mesh.area()
        );
        let grey = mesh.colours.iter().all(|c| *c == [200; 3]);
        assert!(grey, "uncoloured frames use the default grey");
    }

    #[test]
    fn empty_volume_gives_empty_mesh() {
        let volume = TsdfVolume::new(params(VOXEL)).unwrap();
        assert_eq!(extract_surface(&volume), Mesh::default());
    }
}
