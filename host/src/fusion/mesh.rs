//! Triangle mesh type, PLY reading/writing and area-uniform point sampling.

use anyhow::{bail, Context, Result};

/// A triangle mesh (or a point cloud when `triangles` is empty) in world metres.
///
/// `colours` is either empty (no colour) or has one RGB8 entry per vertex. Triangles index
/// `vertices`; their winding is counter-clockwise seen from the side the normal
/// `(v1 - v0) x (v2 - v0)` points to.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    pub colours: Vec<[u8; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Errors if colours are neither absent nor one per vertex, or an index is out of range.
    pub fn validate(&self) -> Result<()> {
        if !self.colours.is_empty() && self.colours.len() != self.vertices.len() {
            bail!(
                "mesh has {} colours for {} vertices",
                self.colours.len(),
                self.vertices.len()
            );
        }
        if let Some((i, v)) = self
            .vertices
            .iter()
            .enumerate()
            .find(|(_, v)| !v.iter().all(|c| c.is_finite()))
        {
            bail!("mesh vertex {i} is not finite: {v:?}");
        }
        let count = self.vertices.len() as u64;
        if let Some(bad) = self
            .triangles
            .iter()
            .flatten()
            .find(|&&i| u64::from(i) >= count)
        {
            bail!("mesh triangle index {bad} out of range for {count} vertices");
        }
        Ok(())
    }

    /// Sum of triangle areas in square metres.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .filter_map(|triangle| self.corners(triangle))
            .map(|[a, b, c]| 0.5 * norm(cross(sub(b, a), sub(c, a))))
            .sum()
    }

    /// The three corner positions (f64) of `triangle`, or `None` if an index is out of range.
    pub(crate) fn corners(&self, triangle: &[u32; 3]) -> Option<[[f64; 3]; 3]> {
        let corner = |i: u32| self.vertices.get(i as usize).map(|p| p.map(f64::from));
        Some([
            corner(triangle[0])?,
            corner(triangle[1])?,
            corner(triangle[2])?,
        ])
    }
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Encodes `mesh` as binary little-endian PLY: vertex `float x,y,z` (+ `uchar red,green,blue`
/// when the mesh has one colour per vertex) and, if there are triangles, a face element with
/// `list uchar int vertex_indices`. A mesh without triangles is written as a point cloud.
pub fn write_ply(mesh: &Mesh) -> Vec<u8> {
    let has_colour = !mesh.vertices.is_empty() && mesh.colours.len() == mesh.vertices.len();
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment corrdepth fusion\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n",
        mesh.vertices.len()
    );
    if has_colour {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if !mesh.triangles.is_empty() {
        header.push_str(&format!("element face {}\n", mesh.triangles.len()));
        header.push_str("property list uchar int vertex_indices\n");
    }
    header.push_str("end_header\n");
    let mut bytes = header.into_bytes();
    for (index, vertex) in mesh.vertices.iter().enumerate() {
        vertex
            .iter()
            .for_each(|c| bytes.extend_from_slice(&c.to_le_bytes()));
        if has_colour {
            bytes.extend_from_slice(&mesh.colours[index]);
        }
    }
    for triangle in &mesh.triangles {
        bytes.push(3);
        triangle
            .iter()
            .for_each(|i| bytes.extend_from_slice(&i.to_le_bytes()));
    }
    bytes
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(name: &str) -> Result<Self> {
        Ok(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            other => bail!("PLY: unknown property type '{other}'"),
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

/// One PLY property: a scalar, or a list with its count type (`count`) and item type.
struct Property {
    name: String,
    value: ScalarType,
    count: Option<ScalarType>,
}

struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// Parses the header; returns the elements, whether the body is ASCII, and the body offset.
fn parse_header(data: &[u8]) -> Result<(Vec<Element>, bool, usize)> {
    const END: &[u8] = b"end_header";
    if !data.starts_with(b"ply") {
        bail!("PLY: file does not start with 'ply'");
    }
    let end = data
        .windows(END.len())
        .position(|w| w == END)
        .context("PLY: no end_header")?;
    let newline = data[end..]
        .iter()
        .position(|&b| b == b'\n')
        .context("PLY: header unterminated")?;
    let text = std::str::from_utf8(&data[..end]).context("PLY: header is not UTF-8")?;
    let (mut elements, mut ascii) = (Vec::<Element>::new(), None);
    for line in text.lines().skip(1) {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", "ascii", _] => ascii = Some(true),
            ["format", "binary_little_endian", _] => ascii = Some(false),
            ["format", other, ..] => bail!("PLY: unsupported format '{other}'"),
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .with_context(|| format!("PLY: bad element count '{count}'"))?,
                properties: Vec::new(),
            }),
            ["property", "list", count, value, name] => {
                let element = elements
                    .last_mut()
                    .context("PLY: property before element")?;
                element.properties.push(Property {
                    name: name.to_string(),
                    value: ScalarType::parse(value)?,
                    count: Some(ScalarType::parse(count)?),
                });
            }
            ["property", value, name] => {
                let element = elements
                    .last_mut()
                    .context("PLY: property before element")?;
                let value = ScalarType::parse(value)?;
                element.properties.push(Property {
                    name: name.to_string(),
                    value,
                    count: None,
                });
            }
            _ => bail!("PLY: unrecognised header line '{line}'"),
        }
    }
    let ascii = ascii.context("PLY: missing format line")?;
    Ok((elements, ascii, end + newline + 1))
}

/// Sequential reader of PLY body values, ASCII tokens or binary little-endian scalars.
enum Body<'a> {
    Ascii(std::str::SplitAsciiWhitespace<'a>),
    Binary(&'a [u8]),
}

impl Body<'_> {
    fn next(&mut self, kind: ScalarType) -> Result<f64> {
        match self {
            Body::Ascii(tokens) => {
                let token = tokens.next().context("PLY: file truncated (ASCII body)")?;
                token
                    .parse::<f64>()
                    .with_context(|| format!("PLY: bad number '{token}'"))
            }
            Body::Binary(rest) => {
                let size = kind.size();
                if rest.len() < size {
                    bail!("PLY: file truncated (binary body)");
                }
                let (bytes, tail) = rest.split_at(size);
                *rest = tail;
                let mut buffer = [0u8; 8];
                buffer[..size].copy_from_slice(bytes);
                let four = [buffer[0], buffer[1], buffer[2], buffer[3]];
                Ok(match kind {
                    ScalarType::I8 => f64::from(buffer[0] as i8),
                    ScalarType::U8 => f64::from(buffer[0]),
                    ScalarType::I16 => f64::from(i16::from_le_bytes([buffer[0], buffer[1]])),
                    ScalarType::U16 => f64::from(u16::from_le_bytes([buffer[0], buffer[1]])),
                    ScalarType::I32 => f64::from(i32::from_le_bytes(four)),
                    ScalarType::U32 => f64::from(u32::from_le_bytes(four)),
                    ScalarType::F32 => f64::from(f32::from_le_bytes(four)),
                    ScalarType::F64 => f64::from_le_bytes(buffer),
                })
            }
        }
    }
}

/// Reads one element instance: scalar values (lists contribute their first item) and the
/// items of the list named `list_name` (if any) into `list`.
fn read_record(
    body: &mut Body,
    element: &Element,
    list_name: &str,
    values: &mut Vec<f64>,
    list: &mut Vec<f64>,
) -> Result<()> {
    values.clear();
    list.clear();
    for property in &element.properties {
        let Some(count_type) = property.count else {
            values.push(body.next(property.value)?);
            continue;
        };
        let count = body.next(count_type)?;
        if !(0.0..=1e6).contains(&count) || count.fract() != 0.0 {
            bail!("PLY: bad list length {count} in element '{}'", element.name);
        }
        values.push(f64::NAN);
        for _ in 0..count as usize {
            let item = body.next(property.value)?;
            if property.name == list_name {
                list.push(item);
            }
        }
    }
    Ok(())
}

/// Reads binary little-endian or ASCII PLY: `vertex` x,y,z (any numeric type), optional
/// red,green,blue (uchar 0..255, or float 0..1) and optional `face` `vertex_indices` (or
/// `vertex_index`) lists, fan-triangulated. Other elements and properties are skipped.
pub fn read_ply(data: &[u8]) -> Result<Mesh> {
    let (elements, ascii, body_start) = parse_header(data)?;
    let mut body = if ascii {
        let text =
            std::str::from_utf8(&data[body_start..]).context("PLY: ASCII body is not UTF-8")?;
        Body::Ascii(text.split_ascii_whitespace())
    } else {
        Body::Binary(&data[body_start..])
    };
    let mut mesh = Mesh::default();
    let (mut values, mut list) = (Vec::new(), Vec::new());
    for element in &elements {
        let find = |name: &str| element.properties.iter().position(|p| p.name == name);
        let position = [find("x"), find("y"), find("z")];
        let colour = [find("red"), find("green"), find("blue")];
        let face_list = ["vertex_indices", "vertex_index"]
            .into_iter()
            .find(|n| find(n).is_some());
        if element.properties.is_empty() {
            continue; // an element without properties occupies no bytes
        }
        for _ in 0..element.count {
            read_record(
                &mut body,
                element,
                face_list.unwrap_or(""),
                &mut values,
                &mut list,
            )?;
            if element.name == "vertex" {
                let [Some(x), Some(y), Some(z)] = position else {
                    bail!("PLY: vertex lacks x, y or z")
                };
                mesh.vertices
                    .push([values[x] as f32, values[y] as f32, values[z] as f32]);
                if let [Some(r), Some(g), Some(b)] = colour {
                    let float = matches!(
                        element.properties[r].value,
                        ScalarType::F32 | ScalarType::F64
                    );
                    let scale = if float { 255.0 } else { 1.0 };
                    mesh.colours.push(
                        [r, g, b].map(|i| (values[i] * scale).round().clamp(0.0, 255.0) as u8),
                    );
                }
            } else if element.name == "face" && face_list.is_some() {
                push_polygon(&mut mesh, &list)?;
            }
        }
    }
    mesh.validate()?;
    Ok(mesh)
}

/// Fan-triangulates a polygon given as vertex indices (as read, f64) onto `mesh.triangles`.
fn push_polygon(mesh: &mut Mesh, indices: &[f64]) -> Result<()> {
    if indices.len() < 3 {
        bail!(
            "PLY: face {} has {} vertex indices; a face needs at least 3",
            mesh.triangles.len(),
            indices.len()
        );
    }
    let as_index = |value: f64| -> Result<u32> {
        if value < 0.0 || value > f64::from(u32::MAX) || value.fract() != 0.0 {
            bail!("PLY: bad face index {value}");
        }
        Ok(value as u32)
    };
    for corner in 2..indices.len() {
        let triangle = [
            as_index(indices[0])?,
            as_index(indices[corner - 1])?,
            as_index(indices[corner])?,
        ];
        mesh.triangles.push(triangle);
    }
    Ok(())
}

/// Samples points on the triangles, uniformly by area at about `spacing_m` metres, plus all
/// vertices. Each triangle is split into `n x n` congruent sub-triangles with
/// `n = ceil(longest edge / spacing)` and contributes their centroids (deterministic, no points
/// shared between neighbouring triangles). A mesh without triangles yields its vertices.
/// Errors for non-positive or non-finite spacing, an invalid mesh, or more than 1e8 samples.
pub fn sample_points(mesh: &Mesh, spacing_m: f64) -> Result<Vec<[f32; 3]>> {
    if !(spacing_m.is_finite() && spacing_m > 0.0) {
        bail!("sample spacing must be positive and finite, got {spacing_m}");
    }
    mesh.validate()?;
    let mut points = mesh.vertices.clone();
    for triangle in &mesh.triangles {
        let Some([a, b, c]) = mesh.corners(triangle) else {
            continue;
        };
        let (ab, ac) = (sub(b, a), sub(c, a));
        let longest = norm(ab).max(norm(ac)).max(norm(sub(c, b)));
        let divisions = (longest / spacing_m).ceil().max(1.0);
        if points.len() as f64 + divisions * divisions > 1e8 {
            bail!("sampling at {spacing_m} m would produce more than 1e8 points");
        }
        let n = divisions as usize;
        let mut push = |s: f64, t: f64| {
            let (s, t) = (s / divisions, t / divisions);
            points.push([0, 1, 2].map(|i| (a[i] + s * ab[i] + t * ac[i]) as f32));
        };
        for i in 0..n {
            for j in 0..n - i {
                push(i as f64 + 1.0 / 3.0, j as f64 + 1.0 / 3.0);
                if i + j + 1 < n {
                    push(i as f64 + 2.0 / 3.0, j as f64 + 2.0 / 3.0);
                }
            }
        }
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Mesh {
        Mesh {
            vertices: vec![
                [0.0, 0.0, 1.0],
                [1.0, 0.0, 1.0],
                [1.0, 1.0, 1.0],
                [0.0, 1.0, 1.0],
            ],
            colours: vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn binary_round_trip_preserves_everything() {
        let mesh = square();
        assert_eq!(read_ply(&write_ply(&mesh)).unwrap(), mesh);
        let cloud = Mesh {
            triangles: Vec::new(),
            colours: Vec::new(),
            ..square()
        };
        assert_eq!(read_ply(&write_ply(&cloud)).unwrap(), cloud);
    }

    #[test]
    fn reads_ascii_point_cloud_and_quads() {
        let text = "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n\
                    property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
                    element face 1\nproperty list uchar uint vertex_index\nend_header\n\
                    0 0 0 1 2 3\n1 0 0 4 5 6\n1 1 0 7 8 9\n0 1 0.5 10 11 12\n4 0 1 2 3\n";
        let mesh = read_ply(text.as_bytes()).unwrap();
        assert_eq!(mesh.vertices[3], [0.0, 1.0, 0.5]);
        assert_eq!(mesh.colours[2], [7, 8, 9]);
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn truncated_and_garbage_files_are_errors() {
        let bytes = write_ply(&square());
        let message = read_ply(&bytes[..bytes.len() - 3]).unwrap_err().to_string();
        assert!(message.contains("truncated"), "{message}");
        assert!(read_ply(b"not a ply file").is_err());
        assert!(read_ply(b"ply\nformat binary_big_endian 1.0\nend_header\n").is_err());
        let bad_index =
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                         property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
                         end_header\n0 0 0\n3 0 0 5\n";
        assert!(read_ply(bad_index.as_bytes()).is_err());
        // A NaN vertex is refused on load (render-mesh drew it, compare-mesh found
        // it only after its search).
        let nan = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
                   property float z\nend_header\n0 0 0\n1 nan 0\n";
        let message = read_ply(nan.as_bytes()).unwrap_err().to_string();
        assert!(message.contains("vertex 1 is not finite"), "{message}");
        // A face of 0 (or 2) indices is one clear error, not a stray index.
        for count in ["0", "2 0 0"] {
            let face = format!(
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                 property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
                 end_header\n0 0 0\n{count}\n"
            );
            let message = read_ply(face.as_bytes()).unwrap_err().to_string();
            assert!(message.contains("a face needs at least 3"), "{message}");
        }
    }

    #[test]
    fn samples_are_uniform_by_area() {
        // Each unit right triangle has longest edge sqrt(2): n = ceil(sqrt(2)/0.1) = 15, so
        // 15^2 = 225 centroids per triangle plus the 4 vertices.
        let points = sample_points(&square(), 0.1).unwrap();
        assert_eq!(points.len(), 4 + 2 * 225);
        // Uniform by area: the mean of the samples is the square's centre (exact up to rounding).
        let mean_x: f64 = points[4..].iter().map(|p| f64::from(p[0])).sum::<f64>() / 450.0;
        assert!((mean_x - 0.5).abs() < 1e-6, "mean x {mean_x}");
        assert!(points
            .iter()
            .all(|p| (0.0..=1.0).contains(&p[0]) && p[2] == 1.0));
        assert!(sample_points(&square(), 0.0).is_err());
        assert_eq!(sample_points(&Mesh::default(), 0.1).unwrap().len(), 0);
    }
}
