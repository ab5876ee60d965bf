//! Sparse projective TSDF volume made of 8x8x8 voxel blocks in a hash map.
//!
//! Voxel `g = [i, j, k]` (global integer index) has its centre at `g * voxel_size` world metres;
//! it lives in block `g.div_euclid(8)` at local index `x + 8*(y + 8*z)` with `[x, y, z] =
//! g.rem_euclid(8)`. Each voxel stores the signed distance divided by the truncation (clamped
//! to [-1, 1], positive in front of the surface), an integration weight and an RGB running
//! average (0..255 floats).

use super::{check_intrinsics, check_pose, invert_rigid, transform_point, Pose};
use anyhow::{bail, Result};
use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

/// Block keys to blocks, hashed with [`KeyHasher`].
type BlockMap<V> = HashMap<[i32; 3], V, BuildHasherDefault<KeyHasher>>;
/// A set of block keys, hashed with [`KeyHasher`].
type KeySet = HashSet<[i32; 3], BuildHasherDefault<KeyHasher>>;

/// A multiply-rotate hash (the Fx hash of rustc) for block keys: about ten
/// times cheaper than the default SipHash, which guards against keys an
/// attacker chooses; block keys come from the caller's own depth maps. The
/// volume's contents never depend on the hash (only the maps' order does,
/// and the surface is extracted in key order).
#[derive(Default)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn write(&mut self, bytes: &[u8]) {
        // A key's three i32 arrive here together (integers hash as raw bytes):
        // one step per 4 bytes.
        let mut words = bytes.chunks_exact(4);
        for word in &mut words {
            self.write_u32(u32::from_le_bytes([word[0], word[1], word[2], word[3]]));
        }
        for &byte in words.remainder() {
            self.write_u64(u64::from(byte));
        }
    }

    fn write_u32(&mut self, value: u32) {
        self.write_u64(u64::from(value));
    }

    fn write_u64(&mut self, value: u64) {
        self.0 = (self.0.rotate_left(5) ^ value).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }

    fn write_usize(&mut self, value: usize) {
        self.write_u64(value as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// Voxels along each side of a block.
pub const BLOCK_SIDE: i32 = 8;
/// Voxels per block (8^3).
pub const BLOCK_VOXELS: usize = 512;
/// Colour assumed for frames integrated without a colour image.
pub const DEFAULT_GREY: f32 = 200.0;
/// The most threads one integration uses ([`TsdfVolume::with_threads`]).
pub const MAX_THREADS: usize = 64;
/// Largest truncation in voxels (bounds the ray samples per pixel).
pub const MAX_TRUNCATION_VOXELS: f64 = 64.0;
/// Largest |voxel index| used, so that block and neighbour index arithmetic cannot overflow i32.
const MAX_VOXEL_INDEX: f64 = 1e9;

/// TSDF parameters; lengths in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TsdfParams {
    /// Edge length of one voxel.
    pub voxel_size: f64,
    /// Truncation distance; must be at least one voxel.
    pub truncation: f64,
    /// Depths outside `[near, far]` are ignored.
    pub near: f64,
    pub far: f64,
    /// Upper bound of the per-voxel weight (each observation adds 1).
    pub max_weight: f32,
}

impl TsdfParams {
    /// Errors unless all values are finite and positive, `near < far` and
    /// `voxel_size <= truncation <= MAX_TRUNCATION_VOXELS * voxel_size`.
    pub fn validate(&self) -> Result<()> {
        let values = [
            ("voxel size", self.voxel_size),
            ("truncation", self.truncation),
            ("near depth", self.near),
            ("far depth", self.far),
            ("max weight", f64::from(self.max_weight)),
        ];
        for (name, value) in values {
            if !value.is_finite() || value <= 0.0 {
                bail!("TSDF {name} is {value}: it must be finite and > 0");
            }
        }
        if self.near >= self.far {
            bail!("TSDF near ({}) must be below far ({})", self.near, self.far);
        }
        let ratio = self.truncation / self.voxel_size;
        if !(1.0..=MAX_TRUNCATION_VOXELS).contains(&ratio) {
            bail!(
                "TSDF truncation ({}) must be 1 to {MAX_TRUNCATION_VOXELS} voxels ({} m)",
                self.truncation,
                self.voxel_size
            );
        }
        Ok(())
    }
}

/// One voxel: 20 bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Voxel {
    /// Signed distance / truncation, in [-1, 1], positive in front of the surface.
    pub sdf: f32,
    /// Number of observations, clamped to `max_weight`; 0 means never observed.
    pub weight: f32,
    /// Running average colour, RGB in 0..255.
    pub colour: [f32; 3],
}

const _: () = assert!(std::mem::size_of::<Voxel>() == 20);

/// A block of 8x8x8 voxels, indexed `x + 8*(y + 8*z)`.
pub type Block = [Voxel; BLOCK_VOXELS];

/// What one `integrate` call did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IntegrationReport {
    /// Pixel subsampling stride used for block allocation.
    pub pixel_stride: usize,
    /// Blocks near this frame's surface (newly allocated or not).
    pub blocks_touched: usize,
    /// Blocks newly allocated by this frame.
    pub blocks_allocated: usize,
    /// Voxel updates performed.
    pub voxels_updated: usize,
}

/// One depth (and optional colour) frame being integrated.
struct Frame<'a> {
    depth: &'a [f32],
    colour: Option<&'a [u8]>,
    width: usize,
    height: usize,
    k: [f64; 4],
}

impl Frame<'_> {
    /// Nearest-pixel depth and colour for a camera-space point, if the pixel has a depth in
    /// `[near, far]`.
    fn sample(&self, camera: [f64; 3], params: &TsdfParams) -> Option<(f64, [f32; 3])> {
        if camera[2] <= 0.0 {
            return None;
        }
        let u = (self.k[0] * camera[0] / camera[2] + self.k[2]).round();
        let v = (self.k[1] * camera[1] / camera[2] + self.k[3]).round();
        if !(u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64) {
            return None;
        }
        let pixel = v as usize * self.width + u as usize;
        let depth = f64::from(self.depth[pixel]);
        if !(depth.is_finite() && depth >= params.near && depth <= params.far) {
            return None;
        }
        let colour = match self.colour {
            Some(rgb) => [0, 1, 2].map(|c| f32::from(rgb[3 * pixel + c])),
            None => [DEFAULT_GREY; 3],
        };
        Some((depth, colour))
    }
}

/// Sparse TSDF volume: a hash map from block coordinates to boxed voxel blocks.
pub struct TsdfVolume {
    params: TsdfParams,
    blocks: BlockMap<Box<Block>>,
    /// The most bytes the blocks may take ([`TsdfVolume::with_memory_limit`]).
    memory_limit: usize,
    /// Threads of one integration ([`TsdfVolume::with_threads`]).
    threads: usize,
}

/// The default of [`TsdfVolume::with_memory_limit`]: 2 GiB of voxel blocks
/// (about 200,000 blocks of 8^3 voxels, 100 M voxels).
pub const DEFAULT_MEMORY_LIMIT: usize = 2 << 30;

/// Bytes one more block costs: the boxed block, and its hash-table slot with the
/// table's growth to twice its entries.
const BLOCK_COST: usize = std::mem::size_of::<Block>()
    + 2 * (std::mem::size_of::<[i32; 3]>() + std::mem::size_of::<usize>() + 1);

impl TsdfVolume {
    /// Creates an empty volume after validating `params`.
    pub fn new(params: TsdfParams) -> Result<Self> {
        params.validate()?;
        Ok(Self {
            params,
            blocks: BlockMap::default(),
            memory_limit: DEFAULT_MEMORY_LIMIT,
            threads: 1,
        })
    }

    /// The same volume integrating each frame on `threads` threads (1 to
    /// [`MAX_THREADS`]): the pixels' rays and then the touched blocks are split between them.
    /// Every voxel is updated by one thread with the same arithmetic, so the
    /// volume is the same whatever the count.
    pub fn with_threads(self, threads: usize) -> Self {
        Self {
            threads: threads.clamp(1, MAX_THREADS),
            ..self
        }
    }

    /// The same volume refusing to grow past `bytes` of blocks: a frame whose
    /// new blocks would pass it is an error before anything is allocated.
    pub fn with_memory_limit(self, bytes: usize) -> Self {
        Self {
            memory_limit: bytes,
            ..self
        }
    }

    pub fn params(&self) -> &TsdfParams {
        &self.params
    }

    /// Number of allocated blocks.
    pub fn block_count(&self) -> usize {
        self.blocks.len()
    }

    /// Bytes held: hash-table slots (key, box pointer, control byte) plus the boxed blocks.
    pub fn memory_bytes(&self) -> usize {
        let slot = std::mem::size_of::<[i32; 3]>() + std::mem::size_of::<Box<Block>>() + 1;
        self.blocks.capacity() * slot + self.blocks.len() * std::mem::size_of::<Block>()
    }

    /// All allocated blocks with their block coordinates (arbitrary order).
    pub fn blocks(&self) -> impl Iterator<Item = ([i32; 3], &Block)> {
        self.blocks.iter().map(|(key, block)| (*key, &**block))
    }

    /// The voxel with global index `index`, if its block is allocated.
    pub fn voxel(&self, index: [i32; 3]) -> Option<&Voxel> {
        let block = self.blocks.get(&index.map(|i| i.div_euclid(BLOCK_SIDE)))?;
        let [x, y, z] = index.map(|i| i.rem_euclid(BLOCK_SIDE) as usize);
        block.get(x + 8 * (y + 8 * z))
    }

    /// World position (metres) of the centre of voxel `index`.
    pub fn voxel_centre(&self, index: [i32; 3]) -> [f64; 3] {
        index.map(|i| f64::from(i) * self.params.voxel_size)
    }

    /// Allocation stride: the largest `s >= 1` with `s * far / min(fx, fy) <= voxel_size`, so
    /// neighbouring sampled rays are at most one voxel apart at the far depth.
    pub fn pixel_stride(&self, k: &[f64; 4]) -> usize {
        let stride = self.params.voxel_size * k[0].min(k[1]) / self.params.far;
        if stride.is_finite() {
            stride.clamp(1.0, 1e6) as usize
        } else {
            1
        }
    }

    /// Fuses one depth map (row-major `height x width`, metres, 0/non-finite = none) seen with
    /// intrinsics `k` from camera-to-world `pose`, with an optional RGB8 HWC colour image.
    ///
    /// Blocks within ±truncation of each sampled pixel's depth along its ray are allocated
    /// (pixels subsampled by [`Self::pixel_stride`]); then every voxel of those blocks is
    /// projected to its nearest pixel and updated with the projective distance
    /// `sdf = depth - z_voxel` (camera z), skipped when the depth is invalid or outside
    /// [near, far] or `sdf < -truncation`, as a weight-1 running average (weight clamped).
    pub fn integrate(
        &mut self,
        depth: &[f32],
        width: usize,
        height: usize,
        k: [f64; 4],
        pose: &Pose,
        colour: Option<&[u8]>,
    ) -> Result<IntegrationReport> {
        let pixels = width.checked_mul(height).filter(|&n| n > 0);
        let Some(pixels) = pixels else {
            bail!("depth image size {width}x{height} is empty")
        };
        if depth.len() != pixels {
            bail!(
                "depth has {} values, expected {width}x{height} = {pixels}",
                depth.len()
            );
        }
        if let Some(rgb) = colour.filter(|rgb| rgb.len() != 3 * pixels) {
            bail!(
                "colour has {} bytes, expected {width}x{height}x3 = {}",
                rgb.len(),
                3 * pixels
            );
        }
        check_intrinsics(&k)?;
        check_pose(pose)?;
        let frame = Frame {
            depth,
            colour,
            width,
            height,
            k,
        };
        let pixel_stride = self.pixel_stride(&k);
        let touched = self.touched_blocks(&frame, pose, pixel_stride);
        let new = touched
            .iter()
            .filter(|k| !self.blocks.contains_key(*k))
            .count();
        let need = (self.blocks.len() + new).saturating_mul(BLOCK_COST);
        if need > self.memory_limit {
            bail!(
                "fusing this frame would take the volume to about {:.2} GiB of voxel blocks ({} blocks of {:.3} m voxels), above the limit of {:.2} GiB: use a larger --voxel, a shorter --depth-range, or raise --memory-limit",
                need as f64 / (1u64 << 30) as f64,
                self.blocks.len() + new,
                self.params.voxel_size,
                self.memory_limit as f64 / (1u64 << 30) as f64
            );
        }
        let world_to_camera = invert_rigid(pose);
        let mut report = IntegrationReport {
            pixel_stride,
            blocks_touched: touched.len(),
            ..Default::default()
        };
        for key in &touched {
            self.blocks.entry(*key).or_insert_with(|| {
                report.blocks_allocated += 1;
                Box::new([Voxel::default(); BLOCK_VOXELS])
            });
        }
        let params = self.params;
        let mut work: Vec<([i32; 3], &mut Block)> = self
            .blocks
            .iter_mut()
            .filter(|(key, _)| touched.contains(*key))
            .map(|(key, block)| (*key, &mut **block))
            .collect();
        let update = |part: &mut [([i32; 3], &mut Block)]| -> usize {
            part.iter_mut()
                .map(|(key, block)| update_block(&params, *key, block, &frame, &world_to_camera))
                .sum()
        };
        report.voxels_updated = in_parts(&mut work, self.threads, update).into_iter().sum();
        Ok(report)
    }

    /// Keys of the blocks containing ray samples (one voxel apart) within ±truncation of the
    /// measured depth of every `stride`-th pixel in each direction.
    fn touched_blocks(&self, frame: &Frame, pose: &Pose, stride: usize) -> KeySet {
        let mut rows: Vec<usize> = (0..frame.height).step_by(stride).collect();
        let sets = in_parts(&mut rows, self.threads, |rows: &mut [usize]| {
            let mut touched = KeySet::default();
            for &v in rows.iter() {
                self.touch_row(frame, pose, stride, v, &mut touched);
            }
            touched
        });
        let mut sets = sets.into_iter();
        let mut touched = sets.next().unwrap_or_default();
        for set in sets {
            touched.extend(set);
        }
        touched
    }

    /// Adds to `touched` the blocks of row `v`'s sampled rays ([`Self::touched_blocks`]).
    fn touch_row(&self, frame: &Frame, pose: &Pose, stride: usize, v: usize, touched: &mut KeySet) {
        let TsdfParams {
            voxel_size,
            truncation,
            near,
            far,
            ..
        } = self.params;
        for u in (0..frame.width).step_by(stride) {
            let depth = f64::from(frame.depth[v * frame.width + u]);
            if !(depth.is_finite() && depth >= near && depth <= far) {
                continue;
            }
            let ray = [
                (u as f64 - frame.k[2]) / frame.k[0],
                (v as f64 - frame.k[3]) / frame.k[1],
                1.0,
            ];
            // The ray in world voxels, per metre of camera z: a sample at depth
            // z is at voxel `origin + direction * z` (the pose applied once per ray).
            let direction =
                [0, 1, 2].map(|a| (0..3).map(|j| pose[a][j] * ray[j]).sum::<f64>() / voxel_size);
            let origin = [0, 1, 2].map(|a| pose[a][3] / voxel_size);
            let z_step = voxel_size / (ray[0] * ray[0] + ray[1] * ray[1] + 1.0).sqrt();
            let steps = (2.0 * truncation / z_step).ceil() as usize;
            // Neighbouring samples of a ray mostly share a block: insert a key
            // only when it changes (the set is the same).
            let mut last = None;
            for step in 0..=steps {
                let z = depth - truncation + step as f64 * z_step;
                if z <= 0.0 {
                    continue;
                }
                let index = [0, 1, 2].map(|a| (origin[a] + direction[a] * z).round());
                if index.iter().all(|i| i.abs() < MAX_VOXEL_INDEX) {
                    let key = index.map(|i| (i as i32).div_euclid(BLOCK_SIDE));
                    if last != Some(key) {
                        touched.insert(key);
                        last = Some(key);
                    }
                }
            }
        }
    }
}

/// `work(part)` on `threads` contiguous parts of `items` (one scoped thread
/// each, the first on this thread), their results in order.
fn in_parts<T: Send, R: Send>(
    items: &mut [T],
    threads: usize,
    work: impl Fn(&mut [T]) -> R + Sync,
) -> Vec<R> {
    let size = items.len().div_ceil(threads.max(1)).max(1);
    if threads <= 1 || items.len() <= size {
        return vec![work(items)];
    }
    let work = &work;
    std::thread::scope(|scope| {
        let mut parts = items.chunks_mut(size);
        let first = parts.next().unwrap_or_default();
        let handles: Vec<_> = parts.map(|part| scope.spawn(move || work(part))).collect();
        let mut results = vec![work(first)];
        for handle in handles {
            match handle.join() {
                Ok(result) => results.push(result),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        results
    })
}

/// Updates every voxel of block `key` from `frame`; returns how many were updated.
fn update_block(
    params: &TsdfParams,
    key: [i32; 3],
    block: &mut Block,
    frame: &Frame,
    world_to_camera: &Pose,
) -> usize {
    let mut updated = 0;
    for (local, voxel) in block.iter_mut().enumerate() {
        let offset = [local % 8, (local / 8) % 8, local / 64];
        let world = [0, 1, 2]
            .map(|a| f64::from(key[a] * BLOCK_SIDE + offset[a] as i32) * params.voxel_size);
        let camera = transform_point(world_to_camera, world);
        let Some((depth, colour)) = frame.sample(camera, params) else {
            continue;
        };
        let sdf = depth - camera[2];
        if sdf < -params.truncation {
            continue;
        }
        let measurement = (sdf / params.truncation).min(1.0) as f32;
        let weight = voxel.weight;
        voxel.sdf = (voxel.sdf * weight + measurement) / (weight + 1.0);
        for (channel, value) in voxel.colour.iter_mut().zip(colour) {
            *channel = (*channel * weight + value) / (weight + 1.0);
        }
        voxel.weight = (weight + 1.0).min(params.max_weight);
        updated += 1;
    }
    updated
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::fusion::mesh::{cross, norm};

    pub const WIDTH: usize = 160;
    pub const HEIGHT: usize = 120;
    pub const K: [f64; 4] = [150.0, 150.0, 79.5, 59.5];

    pub fn params(voxel_size: f64) -> TsdfParams {
        TsdfParams {
            voxel_size,
            truncation: 3.0 * voxel_size,
            near: 0.1,
            far: 6.0,
            max_weight: 64.0,
        }
    }

    /// Camera-to-world pose at `eye` looking at `target` (image y roughly along world +y).
    pub fn look_at(eye: [f64; 3], target: [f64; 3]) -> Pose {
        let normalise = |a: [f64; 3]| a.map(|c| c / norm(a));
        let forward = normalise([0, 1, 2].map(|i| target[i] - eye[i]));
        let right = normalise(cross([0.0, 1.0, 0.0], forward));
        let down = cross(forward, right);
        let mut pose = [[0.0, 0.0, 0.0, 1.0]; 4];
        for row in 0..3 {
            pose[row] = [right[row], down[row], forward[row], eye[row]];
        }
        pose
    }

    /// Renders a depth map (camera z) of whatever `hit` returns: the ray parameter `t > 0` along
    /// the world ray `origin + t * direction`, where `direction` has camera-z component 1, so `t`
    /// is the camera z depth.
    pub fn render_depth(pose: &Pose, hit: impl Fn([f64; 3], [f64; 3]) -> Option<f64>) -> Vec<f32> {
        let origin = [pose[0][3], pose[1][3], pose[2][3]];
        let mut depth = vec![0.0; WIDTH * HEIGHT];
        for v in 0..HEIGHT {
            for u in 0..WIDTH {
                let ray = [(u as f64 - K[2]) / K[0], (v as f64 - K[3]) / K[1], 1.0];
                let direction = [0, 1, 2].map(|r| (0..3).map(|c| pose[r][c] * ray[c]).sum::<f64>());
                depth[v * WIDTH + u] = hit(origin, direction).map_or(0.0, |t| t as f32);
            }
        }
        depth
    }

    /// Nearest intersection of a ray with a sphere.
    pub fn sphere_hit(centre: [f64; 3], radius: f64) -> impl Fn([f64; 3], [f64; 3]) -> Option<f64> {
        move |origin, direction| {
            let offset = [0, 1, 2].map(|i| origin[i] - centre[i]);
            let a: f64 = direction.iter().map(|d| d * d).sum();
            let b: f64 = 2.0 * (0..3).map(|i| direction[i] * offset[i]).sum::<f64>();
            let c: f64 = offset.iter().map(|o| o * o).sum::<f64>() - radius * radius;
            let discriminant = b * b - 4.0 * a * c;
            let t = (-b - discriminant.sqrt()) / (2.0 * a);
            (discriminant >= 0.0 && t > 0.0).then_some(t)
        }
    }

    /// Poses on a circle of radius `distance` around `centre`, looking at it, from `yaws` (deg).
    pub fn orbit(centre: [f64; 3], distance: f64, yaws: &[f64]) -> Vec<Pose> {
        yaws.iter()
            .map(|yaw| {
                let (sin, cos) = yaw.to_radians().sin_cos();
                let eye = [
                    centre[0] + distance * sin,
                    centre[1] - 0.2 * distance * sin,
                    centre[2] - distance * cos,
                ];
                look_at(eye, centre)
            })
            .collect()
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        assert!(TsdfVolume::new(params(0.02)).is_ok());
        let changes: [fn(&mut TsdfParams); 7] = [
            |p| p.voxel_size = 0.0,
            |p| p.voxel_size = f64::NAN,
            |p| p.truncation = 0.01,
            |p| p.truncation = 2.0,
            |p| p.near = 7.0,
            |p| p.far = f64::INFINITY,
            |p| p.max_weight = -1.0,
        ];
        let cases = changes.map(|change| {
            let mut case = params(0.02);
            change(&mut case);
            case
        });
        for case in cases {
            assert!(TsdfVolume::new(case).is_err(), "{case:?} accepted");
        }
    }

    /// A frame whose new blocks would pass the limit is refused before they are
    /// allocated, and the volume is left as it was; under a larger limit the same
    /// frame fuses, and then needs the blocks the check counted.
    #[test]
    fn the_memory_limit_is_checked_before_allocating() {
        let identity = look_at([0.0; 3], [0.0, 0.0, 1.0]);
        let depth = vec![1.0f32; WIDTH * HEIGHT];
        let mut free = TsdfVolume::new(params(0.005)).unwrap();
        let report = free
            .integrate(&depth, WIDTH, HEIGHT, K, &identity, None)
            .unwrap();
        let blocks = report.blocks_allocated;
        assert!(blocks > 10);
        let limit = (blocks - 1) * BLOCK_COST;
        let mut tight = TsdfVolume::new(params(0.005))
            .unwrap()
            .with_memory_limit(limit);
        let err = tight
            .integrate(&depth, WIDTH, HEIGHT, K, &identity, None)
            .unwrap_err();
        assert!(err.to_string().contains("--memory-limit"), "{err}");
        assert_eq!(tight.block_count(), 0);
        let mut enough = TsdfVolume::new(params(0.005))
            .unwrap()
            .with_memory_limit(blocks * BLOCK_COST);
        assert!(enough
            .integrate(&depth, WIDTH, HEIGHT, K, &identity, None)
            .is_ok());
    }

    #[test]
    fn size_mismatches_and_bad_poses_are_errors() {
        let mut volume = TsdfVolume::new(params(0.02)).unwrap();
        let identity = look_at([0.0; 3], [0.0, 0.0, 1.0]);
        let depth = vec![1.0f32; WIDTH * HEIGHT];
        let mut fails = |depth: &[f32], k, pose: &Pose, colour| {
            volume
                .integrate(depth, WIDTH, HEIGHT, k, pose, colour)
                .is_err()
        };
        assert!(fails(&depth[1..], K, &identity, None));
        assert!(fails(&depth, K, &identity, Some(&[0u8; 5])));
        assert!(fails(&depth, [0.0, 1.0, 0.0, 0.0], &identity, None));
        let mut bad_pose = identity;
        bad_pose[1][3] = f64::NAN;
        assert!(fails(&depth, K, &bad_pose, None));
        assert!(volume.integrate(&[], 0, 0, K, &identity, None).is_err());
        assert_eq!(volume.block_count(), 0, "failed calls must not allocate");
        // All-invalid depth (NaN, 0, beyond far) is not an error but allocates nothing.
        let invalid: Vec<f32> = (0..WIDTH * HEIGHT)
            .map(|i| [f32::NAN, 0.0, 9.0][i % 3])
            .collect();
        let report = volume
            .integrate(&invalid, WIDTH, HEIGHT, K, &identity, None)
            .unwrap();
        assert_eq!((report.blocks_allocated, volume.block_count()), (0, 0));
    }

    /// The volume is the same, voxel for voxel, whatever the thread count, and
    /// the same as the straightforward per-sample key computation allocates.
    #[test]
    fn threads_change_nothing() {
        let centre = [0.0, 0.0, 2.0];
        let yaws: Vec<f64> = (0..6).map(|i| -30.0 + 12.0 * i as f64).collect();
        let poses = orbit(centre, 2.0, &yaws);
        let fused = |threads: usize| {
            let mut volume = TsdfVolume::new(params(0.02)).unwrap().with_threads(threads);
            for pose in &poses {
                let depth = render_depth(pose, sphere_hit(centre, 0.5));
                volume
                    .integrate(&depth, WIDTH, HEIGHT, K, pose, None)
                    .unwrap();
            }
            let mut blocks: Vec<([i32; 3], Vec<Voxel>)> = volume
                .blocks()
                .map(|(key, block)| (key, block.to_vec()))
                .collect();
            blocks.sort_by_key(|(key, _)| *key);
            blocks
        };
        let one = fused(1);
        assert!(one.len() > 50);
        for threads in [2, 3, 7] {
            assert!(fused(threads) == one, "{threads} threads");
        }
        // Every allocated block holds a sample of some pixel's ray, computed the
        // direct way (the pose applied to each sample), and each such block is
        // allocated: the keys of the first frame, recomputed naively.
        let volume = {
            let mut volume = TsdfVolume::new(params(0.02)).unwrap();
            let depth = render_depth(&poses[0], sphere_hit(centre, 0.5));
            volume
                .integrate(&depth, WIDTH, HEIGHT, K, &poses[0], None)
                .unwrap();
            volume
        };
        let depth = render_depth(&poses[0], sphere_hit(centre, 0.5));
        let mut naive = std::collections::BTreeSet::new();
        let p = params(0.02);
        for v in 0..HEIGHT {
            for u in 0..WIDTH {
                let d = f64::from(depth[v * WIDTH + u]);
                if !(d.is_finite() && d >= p.near && d <= p.far) {
                    continue;
                }
                let ray = [(u as f64 - K[2]) / K[0], (v as f64 - K[3]) / K[1], 1.0];
                let z_step = p.voxel_size / (ray[0] * ray[0] + ray[1] * ray[1] + 1.0).sqrt();
                let steps = (2.0 * p.truncation / z_step).ceil() as usize;
                for step in 0..=steps {
                    let z = d - p.truncation + step as f64 * z_step;
                    let world = transform_point(&poses[0], ray.map(|r| r * z));
                    let index = world.map(|w| (w / p.voxel_size).round() as i32);
                    naive.insert(index.map(|i| i.div_euclid(BLOCK_SIDE)));
                }
            }
        }
        let allocated: std::collections::BTreeSet<[i32; 3]> =
            volume.blocks().map(|(key, _)| key).collect();
        assert_eq!(allocated, naive);
    }

    #[test]
    fn twenty_frames_integrate_and_reuse_blocks() {
        let mut volume = TsdfVolume::new(params(0.02)).unwrap();
        let centre = [0.0, 0.0, 2.0];
        let yaws: Vec<f64> = (0..20).map(|i| -57.0 + 6.0 * i as f64).collect();
        let colour = vec![90u8; WIDTH * HEIGHT * 3];
        for pose in orbit(centre, 2.0, &yaws) {
            let depth = render_depth(&pose, sphere_hit(centre, 0.5));
            let report = volume
                .integrate(&depth, WIDTH, HEIGHT, K, &pose, Some(&colour))
                .unwrap();
            // fx * voxel / far = 150 * 0.02 / 6 = 0.5, so every pixel is used.
            assert_eq!(report.pixel_stride, 1);
            assert!(report.blocks_touched > 0 && report.voxels_updated > 0);
        }
        // Blocks of an r = 0.5 m sphere shell (band of ±6 cm) fit in the sphere's bounding cube
        // of (1.12 m / 0.16 m + 2)^3 = 729 blocks.
        let blocks = volume.block_count();
        assert!(blocks > 50 && blocks <= 729, "{blocks} blocks");
        let mut voxels = volume.blocks().flat_map(|(_, block)| block.iter());
        let observed = voxels.find(|v| v.weight >= 2.0).unwrap();
        assert!((observed.colour[0] - 90.0).abs() < 1e-3);
        assert!(volume.memory_bytes() >= blocks * 512 * 20);
    }

    #[test]
    fn room_at_two_centimetres_stays_small() {
        // Camera in the middle of a 4 x 3 x 4 m room (y vertical), 8 views 45 deg apart, each
        // pitched 20 deg down/up alternately so floor and ceiling are seen too.
        let half = [2.0, 1.5, 2.0];
        let room = |origin: [f64; 3], direction: [f64; 3]| {
            (0..3)
                .filter(|&a| direction[a] != 0.0)
                .map(|a| (half[a] * direction[a].signum() - origin[a]) / direction[a])
                .fold(None, |best: Option<f64>, t| {
                    Some(best.map_or(t, |b| b.min(t)))
                })
        };
        let room_params = TsdfParams {
            far: 5.0,
            ..params(0.02)
        };
        let mut volume = TsdfVolume::new(room_params).unwrap();
        for view in 0..8 {
            let (sin, cos) = (view as f64 * 45f64).to_radians().sin_cos();
            let pitch = if view % 2 == 0 { 0.36 } else { -0.36 };
            let pose = look_at([0.0; 3], [sin, pitch, cos]);
            volume
                .integrate(&render_depth(&pose, room), WIDTH, HEIGHT, K, &pose, None)
                .unwrap();
        }
        // The whole room surface is 2*4*4 + 4*4*3 = 80 m^2 = 3125 block faces of 0.16 m; the
        // ±6 cm band spans at most two 16 cm block layers, so even fully seen it needs at most
        // ~6250 blocks * 10 KiB = 64 MB. These views see a good part of it (> 1000 blocks).
        let (megabytes, blocks) = (volume.memory_bytes() as f64 / 1e6, volume.block_count());
        assert!(
            blocks > 1000 && megabytes < 70.0,
            "{megabytes} MB for {blocks} blocks"
        );
    }
}
