//! Indexed triangle meshes: OBJ files (through `tobj`), the built-in sphere, torus and Utah
//! teapot, normalisation into the scene and refinement.
//!
//! A [`Mesh`] is validated once, when it is made ([`Mesh::new`], [`Mesh::load_obj`], the
//! built-ins); afterwards it guarantees:
//! - at least one triangle, and every index is `< vertex_count()`;
//! - every position and UV is finite;
//! - every shading normal is either a finite unit vector or exactly `[0, 0, 0]`, which
//!   means "no normal here: shade with the triangle's own normal" (a vertex whose faces'
//!   normals cancel, or that only degenerate triangles touch).
//!
//! Units and frames are the caller's: OBJ coordinates are taken as they are, the built-ins
//! are unit-sized and y-up (the scene frame is the capture camera's: x right, y up, z toward
//! the viewer), and [`Mesh::normalize`] moves a mesh to the scene's convention (centred at
//! the origin, a bounding radius of [`SCENE_RADIUS_MM`]). Triangles are wound
//! counter-clockwise around their shading normals for the built-ins; an OBJ's winding is
//! kept (the tracer does not depend on it, see `render::trace`).
//!
//! Texture coordinates (u, v) are per vertex; a UV seam is a pair of vertices at the same
//! position with different UVs. The built-ins' UVs:
//! - [`uv_sphere`]: u = φ/2π around the +y axis with φ = 0 at −z (the back), so u = ½
//!   faces +z (the default viewer) and u grows to the right (+x) as seen from there;
//!   v = 1 − θ/π with θ the angle from +y (v = 1 at the north pole, 0 at the south pole,
//!   OBJ's "v up" convention). The seam is at the back, φ = 0 (vertices duplicated at u = 0
//!   and u = 1); each pole is one vertex per segment, at the segment's mid-u.
//! - [`torus`]: u = angle around the ring as for the sphere (seam at the back, u = ½ facing
//!   +z), v = angle around the tube (0 on the outer equator, increasing upward), both over
//!   2π; seams at u = 0 and v = 0.
//! - [`teapot`]: each of the 32 Bézier patches maps its own parameters (s, t) onto the
//!   texture's unit square: u = t (around the body), v = 1 − s (down the body). Adjacent
//!   patches meet where one's parameter is 1 and the other's is 0, along the same direction,
//!   so a texture that tiles seamlessly (period 1 in u and v) is continuous across every
//!   patch boundary; the texture's *scale* changes from patch to patch (a patch is one
//!   texture tile whatever its size: the rim is a thin band, the body four large tiles
//!   around), and the handle and spout meet the body where no patch edge is shared (a
//!   visible seam there, as on any teapot mapping). A non-tiling texture repeats once per
//!   patch.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::teapot;
use super::v3::{self, V3};

/// The scene's bounding radius for a mesh (mm): the captured sphere's scene is about this
/// size, so the capture's lights light a normalised mesh as they lit the sphere.
pub const SCENE_RADIUS_MM: f64 = 100.0;

/// An indexed triangle mesh with per-vertex shading normals and UVs (see the module docs for
/// what it guarantees).
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    positions: Vec<V3>,
    normals: Vec<V3>,
    uvs: Vec<[f64; 2]>,
    triangles: Vec<[u32; 3]>,
}

/// What [`Mesh::normalize`] did: `p_new = (p_old − center) · scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The old bounding-box centre (old units).
    pub center: [f64; 3],
    /// New units per old unit.
    pub scale: f64,
}

/// Why a mesh could not be made or loaded.
#[derive(Debug)]
pub struct MeshError {
    file: Option<PathBuf>,
    line: Option<usize>,
    kind: MeshErrorKind,
    io: Option<std::io::Error>,
}

/// The kinds of [`MeshError`], one per thing the caller can fix.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum MeshErrorKind {
    /// The file could not be read (missing, a directory, not UTF-8, …); see
    /// [`std::error::Error::source`].
    Unreadable,
    /// The OBJ text is malformed; says what was expected.
    Syntax(&'static str),
    /// No triangles: no face with three or more vertices.
    NoTriangles,
    /// No texture coordinates; `partial` when some faces have them and others do not.
    MissingTexCoords {
        /// Some faces have `vt` indices, others do not.
        partial: bool,
    },
    /// A position, normal or UV is NaN or infinite; names which.
    NonFinite(&'static str),
    /// A face refers to an element that does not exist (yet).
    IndexOutOfRange {
        /// `"vertex (v)"`, `"texture coordinate (vt)"`, `"normal (vn)"`.
        what: &'static str,
        /// The index as written (one-based, or negative for relative indices).
        index: i64,
        /// How many such elements were defined at that point.
        count: usize,
    },
    /// Per-vertex arrays of different lengths ([`Mesh::new`]); names the array.
    LengthMismatch(&'static str),
    /// [`Mesh::normalize`]: every vertex is at the same point.
    ZeroExtent,
    /// [`Mesh::normalize`]: the radius is not a finite positive number.
    BadRadius,
}

impl MeshError {
    fn new(kind: MeshErrorKind) -> Self {
        MeshError {
            file: None,
            line: None,
            kind,
            io: None,
        }
    }
    fn at(mut self, file: &Path, line: Option<usize>) -> Self {
        self.file = Some(file.to_path_buf());
        self.line = line;
        self
    }
    /// What went wrong.
    pub fn kind(&self) -> &MeshErrorKind {
        &self.kind
    }
    /// The file, for errors from [`Mesh::load_obj`].
    pub fn file(&self) -> Option<&Path> {
        self.file.as_deref()
    }
    /// The one-based line, where it is known.
    pub fn line(&self) -> Option<usize> {
        self.line
    }
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.file, self.line) {
            (Some(file), Some(line)) => write!(f, "{}:{line}: ", file.display())?,
            (Some(file), None) => write!(f, "{}: ", file.display())?,
            (None, _) => write!(f, "mesh: ")?,
        }
        match &self.kind {
            MeshErrorKind::Unreadable => match &self.io {
                Some(e) => write!(f, "cannot read the mesh: {e}"),
                None => write!(f, "cannot read the mesh"),
            },
            MeshErrorKind::Syntax(what) => write!(f, "malformed OBJ: {what}"),
            MeshErrorKind::NoTriangles => {
                write!(
                    f,
                    "the mesh has no triangles (no face with three or more vertices)"
                )
            }
            MeshErrorKind::MissingTexCoords { partial: false } => write!(
                f,
                "the mesh has no texture coordinates (vt); spherefit needs UVs to map the texture"
            ),
            MeshErrorKind::MissingTexCoords { partial: true } => write!(
                f,
                "some faces have no texture coordinates (vt); spherefit needs UVs on every \
                 face to map the texture"
            ),
            MeshErrorKind::NonFinite(what) => write!(f, "a {what} is not finite (NaN or infinity)"),
            MeshErrorKind::IndexOutOfRange { what, index, count } => write!(
                f,
                "a face refers to {what} {index}, but {count} are defined at that point"
            ),
            MeshErrorKind::LengthMismatch(what) => {
                write!(f, "{what} must have one entry per vertex")
            }
            MeshErrorKind::ZeroExtent => write!(f, "every vertex is at the same point"),
            MeshErrorKind::BadRadius => write!(f, "the radius must be finite and positive"),
        }
    }
}

impl std::error::Error for MeshError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.io.as_ref().map(|e| e as _)
    }
}

impl Mesh {
    /// A mesh from its parts. `normals`: `None` (or a zero normal at a vertex) computes
    /// smooth area-weighted vertex normals; given normals are normalised.
    pub fn new(
        positions: Vec<[f64; 3]>,
        normals: Option<Vec<[f64; 3]>>,
        uvs: Vec<[f64; 2]>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Mesh, MeshError> {
        let n = positions.len();
        if uvs.len() != n {
            return Err(MeshError::new(MeshErrorKind::LengthMismatch("UVs")));
        }
        let normals = match normals {
            Some(v) if v.len() != n => {
                return Err(MeshError::new(MeshErrorKind::LengthMismatch("normals")))
            }
            Some(v) => v,
            None => vec![[0.0; 3]; n],
        };
        if triangles.is_empty() {
            return Err(MeshError::new(MeshErrorKind::NoTriangles));
        }
        if !positions.iter().all(|p| v3::is_finite(*p)) {
            return Err(MeshError::new(MeshErrorKind::NonFinite("vertex position")));
        }
        if !normals.iter().all(|p| v3::is_finite(*p)) {
            return Err(MeshError::new(MeshErrorKind::NonFinite("vertex normal")));
        }
        if !uvs.iter().all(|t| t[0].is_finite() && t[1].is_finite()) {
            return Err(MeshError::new(MeshErrorKind::NonFinite(
                "texture coordinate",
            )));
        }
        if let Some(&bad) = triangles.iter().flatten().find(|&&i| i as usize >= n) {
            return Err(MeshError::new(MeshErrorKind::IndexOutOfRange {
                what: "vertex",
                index: i64::from(bad),
                count: n,
            }));
        }
        let mut mesh = Mesh {
            positions,
            normals,
            uvs,
            triangles,
        };
        mesh.fill_normals();
        Ok(mesh)
    }

    /// For the built-ins, whose parts are valid by construction (checked in debug builds).
    pub(crate) fn from_parts(
        positions: Vec<V3>,
        normals: Vec<V3>,
        uvs: Vec<[f64; 2]>,
        triangles: Vec<[u32; 3]>,
    ) -> Mesh {
        debug_assert!(
            positions.len() == normals.len()
                && positions.len() == uvs.len()
                && !triangles.is_empty()
                && triangles
                    .iter()
                    .flatten()
                    .all(|&i| (i as usize) < positions.len())
        );
        let mut mesh = Mesh {
            positions,
            normals,
            uvs,
            triangles,
        };
        mesh.fill_normals();
        mesh
    }

    /// Loads an OBJ file: every object and group in it, polygons triangulated (fan), one
    /// index per vertex (a vertex is split where its `vt` or `vn` differ). Materials are
    /// ignored. Without `vn`, smooth normals are computed (welded by position, so UV seams
    /// do not show as shading seams). Errors name the file and, where it is known, the line.
    pub fn load_obj(path: &Path) -> Result<Mesh, MeshError> {
        let text = spherefit_board::storage::input::read_text(path).map_err(|e| MeshError {
            io: Some(match e {
                spherefit_board::storage::input::InputError::Io(e) => e,
                e => std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()),
            }),
            ..MeshError::new(MeshErrorKind::Unreadable).at(path, None)
        })?;
        // tobj reports no line numbers and does unchecked index arithmetic on some bad
        // indices, so a first pass checks numbers and indices and says where.
        prescan_obj(&text).map_err(|(line, kind)| MeshError::new(kind).at(path, Some(line)))?;
        let options = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ignore_points: true,
            ignore_lines: true,
        };
        let (models, _materials) = tobj::load_obj_buf(&mut text.as_bytes(), &options, |_| {
            Err(tobj::LoadError::OpenFileFailed)
        })
        .map_err(|e| MeshError::new(MeshErrorKind::Syntax(tobj_message(e))).at(path, None))?;

        let mut positions = Vec::new();
        let mut normals = Vec::new();
        let mut uvs = Vec::new();
        let mut triangles = Vec::new();
        let (mut with_uv, mut without_uv) = (0usize, 0usize);
        for model in &models {
            let m = &model.mesh;
            let count = m.positions.len() / 3;
            if m.indices.is_empty() {
                continue;
            }
            if m.texcoords.len() == 2 * count {
                with_uv += 1;
            } else {
                without_uv += 1;
                continue;
            }
            let base = positions.len();
            let Ok(base32) = u32::try_from(base) else {
                return Err(
                    MeshError::new(MeshErrorKind::Syntax("more than 2³² vertices")).at(path, None),
                );
            };
            positions.extend(m.positions.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
            // tobj gives OBJ's v up; kept as is (see the module docs).
            uvs.extend(m.texcoords.chunks_exact(2).map(|t| [t[0], t[1]]));
            if m.normals.len() == 3 * count {
                normals.extend(m.normals.chunks_exact(3).map(|n| [n[0], n[1], n[2]]));
            } else {
                // Missing or partial: the whole object gets computed normals.
                normals.extend(std::iter::repeat_n([0.0; 3], count));
            }
            triangles.extend(
                m.indices
                    .chunks_exact(3)
                    .map(|t| [t[0] + base32, t[1] + base32, t[2] + base32]),
            );
        }
        if without_uv > 0 {
            return Err(MeshError::new(MeshErrorKind::MissingTexCoords {
                partial: with_uv > 0 || models.iter().any(|m| !m.mesh.texcoords.is_empty()),
            })
            .at(path, None));
        }
        if triangles.is_empty() {
            return Err(MeshError::new(MeshErrorKind::NoTriangles).at(path, None));
        }
        Mesh::new(positions, Some(normals), uvs, triangles).map_err(|e| e.at(path, None))
    }

    /// Vertex positions.
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }
    /// Per-vertex shading normals: unit, or `[0, 0, 0]` for "use the face normal".
    pub fn normals(&self) -> &[[f64; 3]] {
        &self.normals
    }
    /// Per-vertex texture coordinates.
    pub fn uvs(&self) -> &[[f64; 2]] {
        &self.uvs
    }
    /// Triangles as vertex indices.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }
    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }
    /// The three corners of triangle `t`.
    pub(crate) fn corners(&self, t: usize) -> [V3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// The mesh as Wavefront OBJ text (positions, UVs with the origin at the bottom left,
    /// unit normals, one `f a/a/a b/b/b c/c/c` per triangle), which [`Mesh::load_obj`] reads
    /// back to the same mesh up to the decimal printing of f64 (shortest round trip, exact).
    pub fn to_obj(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::with_capacity(self.positions.len() * 96);
        s.push_str("# spherefit mesh: scene frame, UV origin bottom-left\n");
        for p in &self.positions {
            let _ = writeln!(s, "v {} {} {}", p[0], p[1], p[2]);
        }
        for t in &self.uvs {
            let _ = writeln!(s, "vt {} {}", t[0], t[1]);
        }
        for n in self.unit_normals() {
            let _ = writeln!(s, "vn {} {} {}", n[0], n[1], n[2]);
        }
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| i + 1);
            let _ = writeln!(s, "f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}");
        }
        s
    }

    /// A unit normal at every vertex, for formats that need one everywhere (OBJ, glTF): the
    /// shading normal, or where it is `[0, 0, 0]` ("the triangle's own", module docs) the
    /// unit normal of some triangle using the vertex.
    pub fn unit_normals(&self) -> Vec<V3> {
        self.normals
            .iter()
            .enumerate()
            .map(|(i, n)| {
                if *n == [0.0; 3] {
                    self.any_face_normal(i as u32)
                } else {
                    *n
                }
            })
            .collect()
    }

    /// The unit normal of some triangle using vertex `v` (for OBJ output).
    fn any_face_normal(&self, v: u32) -> V3 {
        self.triangles
            .iter()
            .find(|t| t.contains(&v))
            .and_then(|t| {
                let [a, b, c] = t.map(|i| self.positions[i as usize]);
                v3::normalized(v3::cross(v3::sub(b, a), v3::sub(c, a)))
            })
            .unwrap_or([0.0, 0.0, 1.0])
    }

    /// The axis-aligned bounding box of the vertices: (min, max).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &self.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }

    /// The largest |coordinate| of any vertex: the scale floating-point error is relative to.
    pub(crate) fn coordinate_scale(&self) -> f64 {
        self.positions
            .iter()
            .flatten()
            .fold(0.0f64, |m, c| m.max(c.abs()))
    }

    /// Moves the mesh to the scene convention: its bounding-box centre to the origin, scaled
    /// uniformly so the farthest vertex is at distance `radius` (normals and UVs unchanged).
    pub fn normalize(&mut self, radius: f64) -> Result<Placement, MeshError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(MeshError::new(MeshErrorKind::BadRadius));
        }
        let (lo, hi) = self.bounds();
        let center = v3::scale(v3::add(lo, hi), 0.5);
        let far = self
            .positions
            .iter()
            .map(|p| v3::norm(v3::sub(*p, center)))
            .fold(0.0f64, f64::max);
        if !(far > 0.0) || !far.is_finite() {
            return Err(MeshError::new(MeshErrorKind::ZeroExtent));
        }
        let scale = radius / far;
        for p in &mut self.positions {
            *p = v3::scale(v3::sub(*p, center), scale);
        }
        Ok(Placement { center, scale })
    }

    /// Splits every triangle into four at its edge midpoints, repeatedly, until there are at
    /// least `min_triangles`. Midpoints are shared between neighbouring triangles (no
    /// cracks); positions and UVs are interpolated linearly and normals normalised, so the
    /// surface's shape does not change: this is for triangle counts (benchmarks, tests).
    /// For a finer curved surface, build the built-ins at a higher resolution instead.
    pub fn refine(&self, min_triangles: usize) -> Mesh {
        let mut mesh = self.clone();
        while mesh.triangles.len() < min_triangles {
            mesh = mesh.subdivide();
        }
        mesh
    }

    fn subdivide(&self) -> Mesh {
        let mut m = self.clone();
        let mut midpoints: HashMap<(u32, u32), u32> = HashMap::new();
        let mut triangles = Vec::with_capacity(4 * self.triangles.len());
        for &[a, b, c] in &self.triangles {
            let mut mid = |i: u32, j: u32| -> u32 {
                let key = (i.min(j), i.max(j));
                *midpoints.entry(key).or_insert_with(|| {
                    let (i, j) = (i as usize, j as usize);
                    let p = v3::scale(v3::add(m.positions[i], m.positions[j]), 0.5);
                    let n = v3::normalized(v3::add(m.normals[i], m.normals[j])).unwrap_or([0.0; 3]);
                    let t = [
                        0.5 * (m.uvs[i][0] + m.uvs[j][0]),
                        0.5 * (m.uvs[i][1] + m.uvs[j][1]),
                    ];
                    m.positions.push(p);
                    m.normals.push(n);
                    m.uvs.push(t);
                    (m.positions.len() - 1) as u32
                })
            };
            let (ab, bc, ca) = (mid(a, b), mid(b, c), mid(c, a));
            triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
        }
        m.triangles = triangles;
        m
    }

    /// Fills every zero normal with the smooth area-weighted normal of the faces around
    /// that position (vertices welded by exact position), normalises the rest; a vertex
    /// whose faces' normals cancel keeps `[0, 0, 0]`.
    fn fill_normals(&mut self) {
        for n in &mut self.normals {
            *n = v3::normalized(*n).unwrap_or([0.0; 3]);
        }
        if self.normals.iter().all(|n| *n != [0.0; 3]) {
            return;
        }
        let key = |p: V3| p.map(|c| (c + 0.0).to_bits()); // +0.0 folds −0 into +0
        let mut welded: HashMap<[u64; 3], V3> = HashMap::new();
        for t in 0..self.triangles.len() {
            let [a, b, c] = self.corners(t);
            // |cross| is twice the area: the sum is area-weighted.
            let face = v3::cross(v3::sub(b, a), v3::sub(c, a));
            for p in [a, b, c] {
                let sum = welded.entry(key(p)).or_insert([0.0; 3]);
                *sum = v3::add(*sum, face);
            }
        }
        for (i, n) in self.normals.iter_mut().enumerate() {
            if *n == [0.0; 3] {
                if let Some(sum) = welded.get(&key(self.positions[i])) {
                    *n = v3::normalized(*sum).unwrap_or([0.0; 3]);
                }
            }
        }
    }
}

/// Checks the numbers and face indices of an OBJ text (what tobj does not locate): the
/// first problem's one-based line and kind.
fn prescan_obj(text: &str) -> Result<(), (usize, MeshErrorKind)> {
    let (mut nv, mut nvt, mut nvn) = (0usize, 0usize, 0usize);
    for (k, line) in text.lines().enumerate() {
        let line_no = k + 1;
        let mut words = line.split_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        let numbers = |need: usize, what: &'static str, syntax: &'static str| {
            let mut count = 0;
            for w in line.split_whitespace().skip(1) {
                let Ok(x) = w.parse::<f64>() else {
                    // tobj stops at the first word that is not a number (a vertex colour
                    // may follow); only the required ones must parse.
                    break;
                };
                if !x.is_finite() {
                    return Err((line_no, MeshErrorKind::NonFinite(what)));
                }
                count += 1;
            }
            if count < need {
                return Err((line_no, MeshErrorKind::Syntax(syntax)));
            }
            Ok(())
        };
        match keyword {
            "v" => {
                numbers(3, "vertex position", "a vertex (v) needs three numbers")?;
                nv += 1;
            }
            "vt" => {
                numbers(
                    2,
                    "texture coordinate",
                    "a texture coordinate (vt) needs two numbers",
                )?;
                nvt += 1;
            }
            "vn" => {
                numbers(3, "vertex normal", "a normal (vn) needs three numbers")?;
                nvn += 1;
            }
            "f" | "l" => {
                for corner in words {
                    let parts: Vec<&str> = corner.split('/').collect();
                    if parts.len() > 3 || parts[0].is_empty() {
                        return Err((
                            line_no,
                            MeshErrorKind::Syntax("a face corner is v, v/vt, v//vn or v/vt/vn"),
                        ));
                    }
                    let kinds = [
                        ("vertex (v)", nv),
                        ("texture coordinate (vt)", nvt),
                        ("normal (vn)", nvn),
                    ];
                    for (part, (what, count)) in parts.iter().zip(kinds) {
                        if part.is_empty() {
                            continue;
                        }
                        let Ok(index) = part.parse::<i64>() else {
                            return Err((
                                line_no,
                                MeshErrorKind::Syntax("a face index is not an integer"),
                            ));
                        };
                        let count_i = i64::try_from(count).unwrap_or(i64::MAX);
                        let ok = if index > 0 {
                            index <= count_i
                        } else {
                            index < 0 && -index <= count_i
                        };
                        if !ok {
                            return Err((
                                line_no,
                                MeshErrorKind::IndexOutOfRange { what, index, count },
                            ));
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok(())
}

fn tobj_message(e: tobj::LoadError) -> &'static str {
    use tobj::LoadError as E;
    match e {
        E::ReadError | E::OpenFileFailed => "the text could not be read",
        E::PositionParseError => "a vertex (v) could not be parsed",
        E::ScalingByZeroError => "a vertex (v) has w = 0",
        E::ColorParseError => "a vertex colour needs three numbers",
        E::NormalParseError => "a normal (vn) could not be parsed",
        E::TexcoordParseError => "a texture coordinate (vt) could not be parsed",
        E::FaceParseError | E::InvalidPolygon => "a face (f) could not be parsed",
        E::MaterialParseError => "a usemtl line has no material name",
        E::InvalidObjectName => "an object name is invalid",
        E::FaceVertexOutOfBounds => "a face refers to a vertex that does not exist",
        E::FaceTexCoordOutOfBounds => "a face refers to a texture coordinate that does not exist",
        E::FaceNormalOutOfBounds => "a face refers to a normal that does not exist",
        E::FaceColorOutOfBounds => "a face refers to a vertex colour that does not exist",
        _ => "tobj could not load it",
    }
}

/// A built-in mesh, by name (`sphere`, `torus`, `teapot`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Builtin {
    /// [`uv_sphere`].
    Sphere,
    /// [`torus`] with a tube radius of [`TORUS_TUBE`].
    Torus,
    /// [`teapot`].
    Teapot,
}

/// The built-in torus's tube radius (its ring radius is 1).
pub const TORUS_TUBE: f64 = 0.4;

/// An unknown built-in mesh name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownBuiltin(pub String);

impl fmt::Display for UnknownBuiltin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown built-in mesh '{}' (known: sphere, torus, teapot)",
            self.0
        )
    }
}

impl std::error::Error for UnknownBuiltin {}

impl FromStr for Builtin {
    type Err = UnknownBuiltin;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sphere" => Ok(Builtin::Sphere),
            "torus" => Ok(Builtin::Torus),
            "teapot" => Ok(Builtin::Teapot),
            _ => Err(UnknownBuiltin(s.to_string())),
        }
    }
}

impl Builtin {
    /// The mesh at the smallest resolution with at least `min_triangles` triangles (and at
    /// least a coarse default: sphere 2 rings, torus 8 × 4, teapot 2 × 2 per patch).
    pub fn mesh(self, min_triangles: usize) -> Mesh {
        let enough = |k: u32, count: fn(u64) -> u64| count(u64::from(k)) >= min_triangles as u64;
        let smallest = |start: u32, count: fn(u64) -> u64| {
            let mut k = start;
            while !enough(k, count) {
                k += 1;
            }
            k
        };
        match self {
            Builtin::Sphere => {
                let k = smallest(2, |k| 4 * k * k - 4 * k);
                uv_sphere(k, 2 * k)
            }
            Builtin::Torus => {
                let k = smallest(4, |k| 4 * k * k);
                torus(2 * k, k, TORUS_TUBE)
            }
            Builtin::Teapot => {
                let n = smallest(2, |n| 64 * n * n - 8 * n);
                teapot(n)
            }
        }
    }
}

/// A unit sphere at the origin, poles on ±y, `rings` bands of latitude (≥ 2) and `segments`
/// of longitude (≥ 3): `2·segments·(rings − 1)` triangles (a pole band has one per
/// segment), exact normals, lat-long UVs (module docs).
pub fn uv_sphere(rings: u32, segments: u32) -> Mesh {
    let (rings, segments) = (rings.max(2), segments.max(3));
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for i in 0..=rings {
        let theta = std::f64::consts::PI * f64::from(i) / f64::from(rings);
        for j in 0..=segments {
            let mut u = f64::from(j) / f64::from(segments);
            if i == 0 || i == rings {
                // One pole vertex per segment, at the segment's middle (the last one of
                // the row is unused).
                u = ((f64::from(j) + 0.5) / f64::from(segments)).min(1.0);
            }
            let phi = 2.0 * std::f64::consts::PI * u;
            let p = if i == 0 {
                [0.0, 1.0, 0.0]
            } else if i == rings {
                [0.0, -1.0, 0.0]
            } else {
                [
                    -theta.sin() * phi.sin(),
                    theta.cos(),
                    -theta.sin() * phi.cos(),
                ]
            };
            positions.push(p);
            uvs.push([u, 1.0 - f64::from(i) / f64::from(rings)]);
        }
    }
    let normals = positions.clone();
    let row = segments + 1;
    let mut triangles = Vec::new();
    for i in 0..rings {
        for j in 0..segments {
            let (a, b) = (i * row + j, i * row + j + 1);
            let (c, d) = ((i + 1) * row + j, (i + 1) * row + j + 1);
            if i == 0 {
                triangles.push([a, c, d]); // a: the north pole's vertex for segment j
            } else if i == rings - 1 {
                triangles.push([a, c, b]); // c: the south pole's vertex for segment j
            } else {
                triangles.push([a, c, b]);
                triangles.push([b, c, d]);
            }
        }
    }
    orient(&positions, &normals, &mut triangles);
    Mesh::from_parts(positions, normals, uvs, triangles)
}

/// A torus around the y axis at the origin: ring radius 1, tube radius `tube` (clamped to
/// (0, 1)), `ring_segments` (≥ 3) × `tube_segments` (≥ 3) quads, exact normals,
/// `2·ring_segments·tube_segments` triangles; UVs in the module docs.
pub fn torus(ring_segments: u32, tube_segments: u32, tube: f64) -> Mesh {
    let (nu, nv) = (ring_segments.max(3), tube_segments.max(3));
    let tube = if tube > 0.0 && tube < 1.0 {
        tube
    } else {
        TORUS_TUBE
    };
    let tau = 2.0 * std::f64::consts::PI;
    let (mut positions, mut normals, mut uvs) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..=nu {
        let u = f64::from(i) / f64::from(nu);
        let (su, cu) = (tau * u).sin_cos();
        for j in 0..=nv {
            let v = f64::from(j) / f64::from(nv);
            let (sv, cv) = (tau * v).sin_cos();
            // Outward normal: radial in the ring plane tilted by the tube angle.
            let n = [-cv * su, sv, -cv * cu];
            let p = [-(1.0 + tube * cv) * su, tube * sv, -(1.0 + tube * cv) * cu];
            positions.push(p);
            normals.push(n);
            uvs.push([u, v]);
        }
    }
    let row = nv + 1;
    let mut triangles = Vec::new();
    for i in 0..nu {
        for j in 0..nv {
            let (a, b) = (i * row + j, i * row + j + 1);
            let (c, d) = ((i + 1) * row + j, (i + 1) * row + j + 1);
            triangles.push([a, c, b]);
            triangles.push([b, c, d]);
        }
    }
    orient(&positions, &normals, &mut triangles);
    Mesh::from_parts(positions, normals, uvs, triangles)
}

/// The Utah teapot (Newell's 32 Bézier patches, see `teapot.rs` for the data's source),
/// each patch tessellated into `n × n` quads (n ≥ 1): `64n² − 8n` triangles (the eight
/// patches that close at the lid's knob and the bottom's centre lose one triangle per
/// quad on that edge). In Newell's units (height 3.15), y up, spout toward +x, the bottom
/// at y = 0. Normals are the patches' analytic normals; where a patch edge collapses to a
/// point (the knob's top, the bottom's centre) the normal is the limit from inside the
/// patch, never NaN. UVs per patch (module docs).
pub fn teapot(n: u32) -> Mesh {
    let (positions, normals, uvs, mut triangles) = teapot::tessellate(n.max(1));
    orient(&positions, &normals, &mut triangles);
    Mesh::from_parts(positions, normals, uvs, triangles)
}

/// Winds each triangle counter-clockwise around its vertices' mean shading normal.
fn orient(positions: &[V3], normals: &[V3], triangles: &mut [[u32; 3]]) {
    for t in triangles {
        let [a, b, c] = t.map(|i| i as usize);
        let face = v3::cross(
            v3::sub(positions[b], positions[a]),
            v3::sub(positions[c], positions[a]),
        );
        let mean = v3::add(v3::add(normals[a], normals[b]), normals[c]);
        if v3::dot(face, mean) < 0.0 {
            t.swap(1, 2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_text_reads_back_to_the_same_mesh() {
        let dir = tempfile::tempdir().unwrap();
        for m in [teapot(3), torus(12, 6, 0.4), uv_sphere(5, 9)] {
            let p = dir.path().join("m.obj");
            std::fs::write(&p, m.to_obj()).unwrap();
            let back = Mesh::load_obj(&p).unwrap();
            // tobj renumbers vertices in the order faces use them: compare triangle corners.
            assert_eq!(back.triangles().len(), m.triangles().len());
            for (tb, tm) in back.triangles().iter().zip(m.triangles()) {
                for (&a, &b) in tb.iter().zip(tm) {
                    let (a, b) = (a as usize, b as usize);
                    assert!(
                        back.positions()[a] == m.positions()[b],
                        "position of vertex {b}"
                    );
                    assert!(back.uvs()[a] == m.uvs()[b], "uv of vertex {b}");
                    if m.normals()[b] != [0.0; 3] {
                        let d = v3::norm(v3::sub(back.normals()[a], m.normals()[b]));
                        assert!(d < 1e-12, "normal of vertex {b}: {d}");
                    }
                }
            }
        }
    }

    /// Normals are unit to this (they are normalised in f64).
    const UNIT_TOLERANCE: f64 = 1e-12;

    fn write_obj(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    static QUAD_WITH_UV: &str = "\
# a unit quad, one polygon
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3 4/4
";

    #[test]
    fn obj_quad_triangulated_with_uvs_and_computed_normals() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = Mesh::load_obj(&write_obj(&dir, "quad.obj", QUAD_WITH_UV)).unwrap();
        assert_eq!(mesh.triangles().len(), 2);
        assert_eq!(mesh.vertex_count(), 4);
        for (p, t) in mesh.positions().iter().zip(mesh.uvs()) {
            // The UVs of this quad equal its xy.
            assert_eq!([p[0], p[1]], *t);
        }
        for n in mesh.normals() {
            assert_eq!(*n, [0.0, 0.0, 1.0]);
        }
    }

    #[test]
    fn obj_normals_from_file_are_normalised_and_kept() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 2\n\
                    f 1/1/1 2/2/1 3/3/1\n";
        let dir = tempfile::tempdir().unwrap();
        let mesh = Mesh::load_obj(&write_obj(&dir, "tri.obj", text)).unwrap();
        assert_eq!(mesh.normals(), &[[0.0, 0.0, 1.0]; 3]);
    }

    #[test]
    fn obj_groups_are_merged_and_relative_indices_work() {
        let text = "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf -3/-3 -2/-2 -1/-1\n\
                    o b\nv 0 0 1\nv 1 0 1\nv 0 1 1\nvt 0 0\nvt 1 0\nvt 0 1\nf 4/4 5/5 6/6\n";
        let dir = tempfile::tempdir().unwrap();
        let mesh = Mesh::load_obj(&write_obj(&dir, "two.obj", text)).unwrap();
        assert_eq!(mesh.triangles().len(), 2);
        assert_eq!(mesh.vertex_count(), 6);
        let z: Vec<f64> = mesh.positions().iter().map(|p| p[2]).collect();
        assert_eq!(z, [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn obj_without_uvs_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_obj(&dir, "bare.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        let err = Mesh::load_obj(&path).unwrap_err();
        assert_eq!(
            err.kind(),
            &MeshErrorKind::MissingTexCoords { partial: false }
        );
        assert_eq!(
            err.to_string(),
            format!(
                "{}: the mesh has no texture coordinates (vt); spherefit needs UVs to map \
                 the texture",
                path.display()
            )
        );
    }

    #[test]
    fn obj_with_uvs_on_some_faces_only_is_partial() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n\
                    f 1/1 2/2 3/3\nf 2 4 3\n";
        let dir = tempfile::tempdir().unwrap();
        let err = Mesh::load_obj(&write_obj(&dir, "half.obj", text)).unwrap_err();
        assert_eq!(
            err.kind(),
            &MeshErrorKind::MissingTexCoords { partial: true }
        );
    }

    #[test]
    fn obj_errors_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let cases: &[(&str, usize, MeshErrorKind)] = &[
            (
                "v 0 0 0\nv 1 nan 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
                2,
                MeshErrorKind::NonFinite("vertex position"),
            ),
            (
                "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 inf\nf 1/1 2/1 3/1\n",
                4,
                MeshErrorKind::NonFinite("texture coordinate"),
            ),
            (
                "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\n\nf 1/1 2/1 4/1\n",
                6,
                MeshErrorKind::IndexOutOfRange {
                    what: "vertex (v)",
                    index: 4,
                    count: 3,
                },
            ),
            (
                // vt index 0 (one-based OBJ): tobj would overflow on it.
                "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/0 2/1 3/1\n",
                5,
                MeshErrorKind::IndexOutOfRange {
                    what: "texture coordinate (vt)",
                    index: 0,
                    count: 1,
                },
            ),
            (
                "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1/-2 2/1 3/1\n",
                5,
                MeshErrorKind::IndexOutOfRange {
                    what: "normal (vn)",
                    index: -2,
                    count: 0,
                },
            ),
            (
                "v 0 0\n",
                1,
                MeshErrorKind::Syntax("a vertex (v) needs three numbers"),
            ),
            (
                "v 0 0 0\nf 1/x 1 1\n",
                2,
                MeshErrorKind::Syntax("a face index is not an integer"),
            ),
        ];
        for (k, (text, line, kind)) in cases.iter().enumerate() {
            let path = write_obj(&dir, &format!("bad{k}.obj"), text);
            let err = Mesh::load_obj(&path).unwrap_err();
            assert_eq!(err.kind(), kind, "case {k}");
            assert_eq!(err.line(), Some(*line), "case {k}");
            let shown = err.to_string();
            assert!(
                shown.starts_with(&format!("{}:{line}: ", path.display())),
                "case {k}: {shown}"
            );
        }
    }

    #[test]
    fn obj_unreadable_and_empty() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.obj");
        let err = Mesh::load_obj(&missing).unwrap_err();
        assert_eq!(err.kind(), &MeshErrorKind::Unreadable);
        assert!(err
            .to_string()
            .starts_with(&format!("{}: cannot read", missing.display())));
        assert!(std::error::Error::source(&err).is_some());
        // A directory is unreadable too.
        assert_eq!(
            Mesh::load_obj(dir.path()).unwrap_err().kind(),
            &MeshErrorKind::Unreadable
        );
        let path = write_obj(&dir, "empty.obj", "# nothing\nv 0 0 0\nvt 0 0\n");
        assert_eq!(
            Mesh::load_obj(&path).unwrap_err().kind(),
            &MeshErrorKind::NoTriangles
        );
    }

    #[test]
    fn new_validates() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let t = vec![[0.0, 0.0]; 3];
        let err = Mesh::new(p.clone(), None, t.clone(), vec![[0, 1, 3]]).unwrap_err();
        assert!(matches!(
            err.kind(),
            MeshErrorKind::IndexOutOfRange {
                index: 3,
                count: 3,
                ..
            }
        ));
        let err = Mesh::new(p.clone(), None, vec![[0.0, 0.0]; 2], vec![[0, 1, 2]]).unwrap_err();
        assert_eq!(err.kind(), &MeshErrorKind::LengthMismatch("UVs"));
        let bad_n = Some(vec![[0.0, 0.0, f64::NAN]; 3]);
        let err = Mesh::new(p.clone(), bad_n, t.clone(), vec![[0, 1, 2]]).unwrap_err();
        assert_eq!(err.kind(), &MeshErrorKind::NonFinite("vertex normal"));
        assert_eq!(
            Mesh::new(p, None, t, vec![]).unwrap_err().kind(),
            &MeshErrorKind::NoTriangles
        );
    }

    #[test]
    fn area_weighted_normals() {
        // Two faces at a shared vertex 0: a big one in z = 0 (area 8) and a small one in
        // x = 0 (area 0.5): the normal at 0 leans toward +z by the area ratio.
        let p = vec![
            [0.0, 0.0, 0.0],
            [4.0, 0.0, 0.0],
            [0.0, 4.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        let mesh = Mesh::new(p, None, vec![[0.0; 2]; 5], vec![[0, 1, 2], [0, 3, 4]]).unwrap();
        let n = mesh.normals()[0];
        let expect = v3::normalized([1.0, 0.0, 16.0]).unwrap();
        for k in 0..3 {
            assert!((n[k] - expect[k]).abs() < UNIT_TOLERANCE, "{n:?}");
        }
    }

    #[test]
    fn normalize_centres_and_scales() {
        let mut mesh = uv_sphere(8, 16);
        for p in &mut mesh.positions {
            *p = [p[0] * 3.0 + 10.0, p[1] * 3.0 - 5.0, p[2] * 3.0 + 1.0];
        }
        let placed = mesh.normalize(SCENE_RADIUS_MM).unwrap();
        assert!((placed.scale - 100.0 / 3.0).abs() < 1e-9);
        let far = mesh
            .positions()
            .iter()
            .map(|p| v3::norm(*p))
            .fold(0.0, f64::max);
        assert!((far - SCENE_RADIUS_MM).abs() < 1e-9);
        let (lo, hi) = mesh.bounds();
        for k in 0..3 {
            assert!((lo[k] + hi[k]).abs() < 1e-9);
        }
        assert_eq!(
            mesh.normalize(0.0).unwrap_err().kind(),
            &MeshErrorKind::BadRadius
        );
    }

    #[test]
    fn refine_reaches_count_without_changing_shape() {
        let mesh = torus(8, 4, 0.4);
        let fine = mesh.refine(1000);
        assert!(fine.triangles().len() >= 1000);
        assert_eq!(fine.triangles().len(), mesh.triangles().len() * 16);
        assert_eq!(fine.bounds(), mesh.bounds());
        // Shared midpoints: Euler characteristic of a closed torus surface with seams
        // duplicated stays as before: V grows by exactly one vertex per edge.
        let edges: std::collections::HashSet<(u32, u32)> = mesh
            .triangles()
            .iter()
            .flat_map(|&[a, b, c]| [(a, b), (b, c), (c, a)])
            .map(|(i, j)| (i.min(j), i.max(j)))
            .collect();
        assert_eq!(
            mesh.refine(mesh.triangles().len() + 1).vertex_count(),
            mesh.vertex_count() + edges.len()
        );
    }

    #[test]
    fn builtins_reach_the_requested_count_and_have_finite_unit_normals() {
        for kind in [Builtin::Sphere, Builtin::Torus, Builtin::Teapot] {
            for min in [0, 100, 5000] {
                let mesh = kind.mesh(min);
                assert!(mesh.triangles().len() >= min, "{kind:?} {min}");
                for (i, n) in mesh.normals().iter().enumerate() {
                    assert!(
                        (v3::norm(*n) - 1.0).abs() < UNIT_TOLERANCE,
                        "{kind:?}: vertex {i} normal {n:?}"
                    );
                }
                assert!(mesh.uvs().iter().flatten().all(|t| (0.0..=1.0).contains(t)));
            }
        }
        assert_eq!(teapot(40).triangles().len(), 64 * 40 * 40 - 8 * 40);
        assert_eq!(uv_sphere(10, 20).triangles().len(), 2 * 20 * 9);
        assert_eq!("teapot".parse::<Builtin>(), Ok(Builtin::Teapot));
        let err = "cube".parse::<Builtin>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown built-in mesh 'cube' (known: sphere, torus, teapot)"
        );
    }

    #[test]
    fn builtin_winding_agrees_with_normals_and_points_outward() {
        let outward = |mesh: &Mesh, from: &dyn Fn(V3) -> V3| {
            for t in 0..mesh.triangles().len() {
                let [a, b, c] = mesh.corners(t);
                let face = v3::cross(v3::sub(b, a), v3::sub(c, a));
                let centroid = v3::scale(v3::add(v3::add(a, b), c), 1.0 / 3.0);
                assert!(v3::norm(face) > 0.0, "triangle {t} is degenerate");
                assert!(
                    v3::dot(face, v3::sub(centroid, from(centroid))) > 0.0,
                    "triangle {t}"
                );
                for i in mesh.triangles()[t] {
                    assert!(
                        v3::dot(face, mesh.normals()[i as usize]) > 0.0,
                        "triangle {t}"
                    );
                }
            }
        };
        outward(&uv_sphere(12, 24), &|_| [0.0; 3]);
        // The torus's outside is away from the nearest point of its ring.
        outward(&torus(24, 12, 0.4), &|p| {
            v3::normalized([p[0], 0.0, p[2]]).unwrap()
        });
    }
}
