//! Triangle meshes: OBJ (tobj) and STL (stl_io) loading, vertex welding, checks for
//! watertightness and face orientation, volume and centre of mass, and exact signed
//! distance: parry's triangle mesh (its bounding-volume hierarchy and point projection;
//! `multigrasp bench sdf` measured it faster than the hand-written BVH it replaced).
//!
//! A closed, consistently oriented mesh takes its sign from parry's angle-weighted
//! pseudo-normals (Baerentzen and Aanaes 2005), exact. Anything else (holes, duplicated faces, non-manifold
//! fins, flipped faces: what scans and asset libraries contain) is refused under
//! [`Repair::None`]; under [`Repair::Auto`] it is repaired: duplicates dropped, faces
//! oriented consistently per component, and inside/outside taken from the generalised
//! winding number ([`super::winding`]), which survives holes. Faces that do not separate
//! inside from outside (fins, internal walls) are dropped from the distance, and a soup in
//! which too little of the area separates anything is refused as not a solid.

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use parry3d_f64::math::Vector as PVector;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{TriMesh as ParryMesh, TriMeshFlags};

use super::ObjectError;
use super::winding::WindingTree;

/// What to do with a mesh that is not closed, manifold and consistently oriented.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Repair {
    /// Refuse it, naming the defect.
    None,
    /// Repair it (winding-number sign) and report what was found.
    #[default]
    Auto,
}

impl Repair {
    /// Whether this is the default (kept out of stored definitions, so ids do not change).
    pub fn is_default(&self) -> bool {
        *self == Repair::Auto
    }
}

/// At least this fraction of a repaired mesh's area must separate inside from outside.
const MIN_SEPARATING_AREA: f64 = 0.5;

/// A triangle mesh with outward normals: closed and consistently oriented, or repaired (then
/// its sign comes from the winding number).
#[derive(Debug, Clone)]
pub struct TriMesh {
    /// Vertex positions.
    pub vertices: Vec<Vector3<f64>>,
    /// Triangles (counter-clockwise seen from outside).
    pub faces: Vec<[u32; 3]>,
    face_normals: Vec<Vector3<f64>>,
    /// parry's mesh: its BVH, point projection and (closed meshes) pseudo-normal sign.
    shape: ParryMesh,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    /// Set on repaired meshes: the sign is `winding > 1/2`, not the pseudo-normals'.
    winding: Option<WindingTree>,
}

/// What the checks found in a mesh.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshReport {
    /// Triangles after welding.
    pub faces: usize,
    /// Vertices after welding.
    pub vertices: usize,
    /// Triangles with (almost) zero area, dropped.
    pub degenerate_faces: usize,
    /// Edges used by one triangle only (holes).
    pub boundary_edges: usize,
    /// Edges used by more than two triangles.
    pub nonmanifold_edges: usize,
    /// Edges whose two triangles run them in the same direction (flipped faces).
    pub misoriented_edges: usize,
    /// Signed volume before any fix (negative: all faces point inward).
    pub volume: f64,
    /// Whether every face was flipped because all pointed inward.
    pub flipped: bool,
    /// Whether the mesh was repaired (open, non-manifold or inconsistently oriented).
    pub repaired: bool,
    /// Faces that repeat another face's vertices, dropped (repair only).
    pub duplicate_faces: usize,
    /// Faces turned around to agree with their neighbours or to face outward (repair only).
    pub reoriented_faces: usize,
    /// Faces that separate nothing (fins, internal walls), dropped (repair only).
    pub dropped_faces: usize,
    /// Connected components (through shared vertices) of the mesh as read.
    pub components: usize,
}

impl MeshReport {
    /// The defects found, in words (empty for a clean mesh).
    pub fn defects(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut say = |n: usize, what: &str| {
            if n > 0 {
                out.push(format!("{n} {what}"));
            }
        };
        say(self.boundary_edges, "boundary edges (holes)");
        say(self.nonmanifold_edges, "non-manifold edges");
        say(self.misoriented_edges, "edges with flipped faces");
        say(self.duplicate_faces, "duplicated faces");
        say(
            self.dropped_faces,
            "faces that bound no volume (fins, inner walls) dropped",
        );
        say(self.reoriented_faces, "faces turned around");
        say(self.degenerate_faces, "zero-area faces dropped");
        if self.components > 1 {
            out.push(format!(
                "{} components (taken as their union)",
                self.components
            ));
        }
        out
    }
}

/// Vertex positions and triangles as read from a file.
pub type MeshData = (Vec<Vector3<f64>>, Vec<[u32; 3]>);

/// Reads an OBJ or STL file (by extension) into positions and triangles (scaled).
pub fn read_mesh_file(path: &Path, scale: f64) -> Result<MeshData, ObjectError> {
    let bad = |message: String| ObjectError::Mesh {
        path: path.to_path_buf(),
        message,
    };
    if !path.is_file() {
        return Err(ObjectError::MissingFile {
            path: path.to_path_buf(),
        });
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let (positions, faces): (Vec<Vector3<f64>>, Vec<[u32; 3]>) = match ext.as_str() {
        "obj" => {
            let opts = tobj::LoadOptions {
                triangulate: true,
                single_index: true,
                ignore_points: true,
                ignore_lines: true,
            };
            let (models, _) = tobj::load_obj(path, &opts)
                .map_err(|e| bad(format!("not a readable OBJ file: {e}")))?;
            let mut pos = Vec::new();
            let mut faces = Vec::new();
            for m in models {
                let base = pos.len() as u32;
                for c in m.mesh.positions.chunks_exact(3) {
                    pos.push(Vector3::new(
                        f64::from(c[0]),
                        f64::from(c[1]),
                        f64::from(c[2]),
                    ));
                }
                for t in m.mesh.indices.chunks_exact(3) {
                    faces.push([base + t[0], base + t[1], base + t[2]]);
                }
            }
            (pos, faces)
        }
        "stl" => {
            let mut f = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
            let mesh = stl_io::read_stl(&mut f)
                .map_err(|e| bad(format!("not a readable STL file: {e}")))?;
            let pos = mesh
                .vertices
                .iter()
                .map(|v| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])))
                .collect();
            let faces = mesh
                .faces
                .iter()
                .map(|t| {
                    [
                        t.vertices[0] as u32,
                        t.vertices[1] as u32,
                        t.vertices[2] as u32,
                    ]
                })
                .collect();
            (pos, faces)
        }
        other => {
            return Err(bad(format!(
                "unknown mesh format {other:?}: use .obj or .stl"
            )));
        }
    };
    if positions.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(bad(
            "a vertex has a coordinate that is not a finite number".into()
        ));
    }
    if faces
        .iter()
        .flatten()
        .any(|&i| i as usize >= positions.len())
    {
        return Err(bad("a face refers to a vertex that does not exist".into()));
    }
    let positions = positions.into_iter().map(|p| p * scale).collect();
    Ok((positions, faces))
}

impl TriMesh {
    /// Welds, checks and indexes a closed, consistently oriented mesh, refusing any other
    /// ([`Repair::None`]). `path` labels errors.
    pub fn new(
        path: &Path,
        positions: Vec<Vector3<f64>>,
        faces: Vec<[u32; 3]>,
    ) -> Result<(TriMesh, MeshReport), ObjectError> {
        TriMesh::with_repair(path, positions, faces, Repair::None)
    }

    /// Welds, checks and indexes a mesh; an open, non-manifold or inconsistently oriented
    /// one is refused or repaired as `repair` says. `path` labels errors.
    pub fn with_repair(
        path: &Path,
        positions: Vec<Vector3<f64>>,
        faces: Vec<[u32; 3]>,
        repair: Repair,
    ) -> Result<(TriMesh, MeshReport), ObjectError> {
        let bad = |message: String| ObjectError::Mesh {
            path: path.to_path_buf(),
            message,
        };
        if faces.is_empty() || positions.is_empty() {
            return Err(bad("the mesh is empty (no triangles)".into()));
        }
        if let Some((i, f)) = faces
            .iter()
            .enumerate()
            .find(|(_, f)| f.iter().any(|&v| v as usize >= positions.len()))
        {
            return Err(bad(format!(
                "face {i} refers to vertex {} of {} (indices {f:?})",
                f.iter().copied().max().unwrap_or(0),
                positions.len()
            )));
        }
        if let Some(i) = positions
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(bad(format!(
                "vertex {i} has a coordinate that is not a finite number ({:?})",
                [positions[i].x, positions[i].y, positions[i].z]
            )));
        }
        // Weld vertices that coincide up to 1e-9 of the mesh size.
        let (lo, hi) = positions.iter().fold(
            (
                Vector3::repeat(f64::INFINITY),
                Vector3::repeat(f64::NEG_INFINITY),
            ),
            |(lo, hi), p| (lo.inf(p), hi.sup(p)),
        );
        let size = (hi - lo).norm();
        if size <= 0.0 {
            return Err(bad("degenerate: all vertices are at one point".into()));
        }
        let q = size * 1e-9;
        let mut map: HashMap<[i64; 3], u32> = HashMap::new();
        let mut remap = Vec::with_capacity(positions.len());
        let mut vertices = Vec::new();
        for p in &positions {
            let key = [
                ((p.x - lo.x) / q).round() as i64,
                ((p.y - lo.y) / q).round() as i64,
                ((p.z - lo.z) / q).round() as i64,
            ];
            let id = *map.entry(key).or_insert_with(|| {
                vertices.push(*p);
                (vertices.len() - 1) as u32
            });
            remap.push(id);
        }
        let mut report = MeshReport::default();
        let mut tris = Vec::with_capacity(faces.len());
        for f in &faces {
            let t = [
                remap[f[0] as usize],
                remap[f[1] as usize],
                remap[f[2] as usize],
            ];
            let area2 = (vertices[t[1] as usize] - vertices[t[0] as usize])
                .cross(&(vertices[t[2] as usize] - vertices[t[0] as usize]))
                .norm();
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || area2 <= size * size * 1e-14 {
                report.degenerate_faces += 1;
                continue;
            }
            tris.push(t);
        }
        if tris.is_empty() {
            return Err(bad(format!(
                "degenerate: all {} triangles have zero area",
                faces.len()
            )));
        }
        // Edge use: undirected counts and directed duplicates.
        let mut undirected: HashMap<(u32, u32), u32> = HashMap::new();
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &tris {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *undirected.entry((a.min(b), a.max(b))).or_default() += 1;
                *directed.entry((a, b)).or_default() += 1;
            }
        }
        report.boundary_edges = undirected.values().filter(|&&c| c == 1).count();
        report.nonmanifold_edges = undirected.values().filter(|&&c| c > 2).count();
        report.misoriented_edges = directed.values().filter(|&&c| c > 1).count();
        report.faces = tris.len();
        report.vertices = vertices.len();
        let volume: f64 = tris
            .iter()
            .map(|t| {
                vertices[t[0] as usize]
                    .dot(&vertices[t[1] as usize].cross(&vertices[t[2] as usize]))
                    / 6.0
            })
            .sum();
        report.volume = volume;
        report.components = components(&tris, vertices.len());
        // Several components may intersect (a handle through a cup's wall), where the nearest
        // face's pseudo-normal no longer tells inside from outside: repaired as their union.
        let defective = report.boundary_edges + report.nonmanifold_edges + report.misoriented_edges
            > 0
            || report.components > 1;
        if defective && repair == Repair::Auto {
            return repaired(path, vertices, tris, report, size);
        }
        if report.boundary_edges > 0 {
            let (a, b) = undirected
                .iter()
                .filter(|(_, c)| **c == 1)
                .map(|(e, _)| *e)
                .min()
                .expect("counted");
            return Err(bad(format!(
                "not watertight: {} edges belong to one triangle only (a hole), e.g. between vertices {a} and {b}",
                report.boundary_edges
            )));
        }
        if report.nonmanifold_edges > 0 {
            return Err(bad(format!(
                "not a manifold: {} edges are shared by more than two triangles",
                report.nonmanifold_edges
            )));
        }
        if report.misoriented_edges > 0 {
            return Err(bad(format!(
                "inconsistent face orientation: {} edges are run in the same direction by both of their triangles (flipped faces)",
                report.misoriented_edges
            )));
        }
        if volume.abs() <= size * size * size * 1e-12 {
            return Err(bad("degenerate: the mesh encloses no volume".into()));
        }
        if volume < 0.0 {
            // Consistently inward: flip every face (safe, and reported).
            for t in &mut tris {
                t.swap(1, 2);
            }
            report.flipped = true;
            report.reoriented_faces = tris.len();
        }
        let mesh = TriMesh::index(vertices, tris, None).map_err(bad)?;
        Ok((mesh, report))
    }

    /// Whether the sign comes from the winding number (a repaired mesh).
    pub fn is_repaired(&self) -> bool {
        self.winding.is_some()
    }

    fn index(
        vertices: Vec<Vector3<f64>>,
        faces: Vec<[u32; 3]>,
        winding: Option<WindingTree>,
    ) -> Result<TriMesh, String> {
        let face_normals: Vec<Vector3<f64>> = faces
            .iter()
            .map(|t| {
                let (a, b, c) = (
                    vertices[t[0] as usize],
                    vertices[t[1] as usize],
                    vertices[t[2] as usize],
                );
                (b - a).cross(&(c - a)).normalize()
            })
            .collect();
        // Bounds of the vertices in use (a repair may leave some unused).
        let (lo, hi) = faces.iter().flatten().fold(
            (
                Vector3::repeat(f64::INFINITY),
                Vector3::repeat(f64::NEG_INFINITY),
            ),
            |(lo, hi), &i| (lo.inf(&vertices[i as usize]), hi.sup(&vertices[i as usize])),
        );
        let points: Vec<PVector> = vertices
            .iter()
            .map(|p| PVector::new(p.x, p.y, p.z))
            .collect();
        // A closed, consistently oriented mesh gets pseudo-normals (the exact sign); a
        // repaired one is only projected onto (its sign is the winding number's).
        let flags = if winding.is_some() {
            TriMeshFlags::empty()
        } else {
            TriMeshFlags::ORIENTED
        };
        let shape = ParryMesh::with_flags(points, faces.clone(), flags)
            .map_err(|e| format!("the triangle mesh could not be indexed: {e}"))?;
        Ok(TriMesh {
            vertices,
            faces,
            face_normals,
            shape,
            lo,
            hi,
            winding,
        })
    }

    fn tri(&self, f: usize) -> [Vector3<f64>; 3] {
        let t = self.faces[f];
        [
            self.vertices[t[0] as usize],
            self.vertices[t[1] as usize],
            self.vertices[t[2] as usize],
        ]
    }

    /// Signed distance (negative inside) and the unit direction from the closest surface
    /// point to `p` (the gradient), exact.
    pub fn signed_distance(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let q = PVector::new(p.x, p.y, p.z);
        let proj = self.shape.project_local_point(q, false);
        let c = Vector3::new(proj.point.x, proj.point.y, proj.point.z);
        let diff = p - c;
        let d = diff.norm();
        let inside = match &self.winding {
            Some(w) => w.winding_number(p) > 0.5,
            None => proj.is_inside,
        };
        let dir = if d > 1e-12 {
            diff / d
        } else {
            self.face_normals[proj.subshape as usize]
        };
        if inside { (-d, -dir) } else { (d, dir) }
    }

    /// Volume and centre of mass of the enclosed solid (uniform density).
    pub fn volume_and_centroid(&self) -> (f64, Vector3<f64>) {
        let mut vol = 0.0;
        let mut c = Vector3::zeros();
        for f in 0..self.faces.len() {
            let [a, b, d] = self.tri(f);
            let v = a.dot(&b.cross(&d)) / 6.0;
            vol += v;
            c += (a + b + d) * (v / 4.0);
        }
        (vol, c / vol)
    }

    /// Second moment of the enclosed volume about the origin: the integral of x x^T (m^5),
    /// summed over the signed tetrahedra (origin, a, b, c) of the faces; a tetrahedron's is
    /// det(A) A C A^T with A = [a b c] and C = (1 + I)/120 (ones plus identity, over 120).
    pub fn second_moment(&self) -> Matrix3<f64> {
        let canonical = (Matrix3::repeat(1.0) + Matrix3::identity()) / 120.0;
        let mut s = Matrix3::zeros();
        for f in 0..self.faces.len() {
            let [a, b, c] = self.tri(f);
            let m = Matrix3::from_columns(&[a, b, c]);
            s += m * canonical * m.transpose() * m.determinant();
        }
        s
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.tri(f);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// `n` points spread over the surface (area-weighted, deterministic for a seed), with
    /// their face normals.
    pub fn sample_surface(&self, n: usize, seed: u64) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        let mut cum = Vec::with_capacity(self.faces.len());
        let mut total = 0.0;
        for f in 0..self.faces.len() {
            let [a, b, c] = self.tri(f);
            total += 0.5 * (b - a).cross(&(c - a)).norm();
            cum.push(total);
        }
        let mut rng = crate::math::Rng::new(seed);
        (0..n)
            .map(|_| {
                let u = rng.uniform() * total;
                let f = cum.partition_point(|&x| x < u).min(self.faces.len() - 1);
                let [a, b, c] = self.tri(f);
                let (mut r1, mut r2) = (rng.uniform(), rng.uniform());
                if r1 + r2 > 1.0 {
                    r1 = 1.0 - r1;
                    r2 = 1.0 - r2;
                }
                (a + (b - a) * r1 + (c - a) * r2, self.face_normals[f])
            })
            .collect()
    }

    /// Axis-aligned bounds.
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.lo, self.hi)
    }
}

/// Connected components of the faces through shared vertices.
fn components(tris: &[[u32; 3]], n_vertices: usize) -> usize {
    let mut parent: Vec<u32> = (0..n_vertices as u32).collect();
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    for t in tris {
        let a = root(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = root(&mut parent, v);
            if a != b {
                parent[b as usize] = a;
            }
        }
    }
    let used: HashSet<u32> = tris.iter().flatten().copied().collect();
    used.iter().filter(|&&v| root(&mut parent, v) == v).count()
}

/// The repair path of [`TriMesh::with_repair`]: duplicates dropped, faces oriented
/// consistently across manifold edges and outward per component, the sign from the winding
/// number, and faces that separate nothing dropped.
fn repaired(
    path: &Path,
    vertices: Vec<Vector3<f64>>,
    mut tris: Vec<[u32; 3]>,
    mut report: MeshReport,
    size: f64,
) -> Result<(TriMesh, MeshReport), ObjectError> {
    let bad = |message: String| ObjectError::Mesh {
        path: path.to_path_buf(),
        message,
    };
    report.repaired = true;
    let before = tris.len();
    let mut seen = HashSet::new();
    tris.retain(|t| {
        let mut k = *t;
        k.sort_unstable();
        seen.insert(k)
    });
    report.duplicate_faces = before - tris.len();
    let input = tris.clone();
    // Orient: breadth-first over edges with exactly two faces, each neighbour made to run
    // the shared edge the other way.
    let mut edge_faces: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
    for (f, t) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            edge_faces
                .entry((a.min(b), a.max(b)))
                .or_default()
                .push(f as u32);
        }
    }
    let runs = |t: &[u32; 3], a: u32, b: u32| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b);
    let mut component = vec![u32::MAX; tris.len()];
    let mut n_comp = 0u32;
    for start in 0..tris.len() {
        if component[start] != u32::MAX {
            continue;
        }
        component[start] = n_comp;
        let mut queue = VecDeque::from([start]);
        while let Some(f) = queue.pop_front() {
            let t = tris[f];
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let shared = &edge_faces[&(a.min(b), a.max(b))];
                if shared.len() != 2 {
                    continue;
                }
                let g = if shared[0] as usize == f {
                    shared[1]
                } else {
                    shared[0]
                } as usize;
                if component[g] != u32::MAX {
                    continue;
                }
                component[g] = n_comp;
                if runs(&tris[g], a, b) {
                    tris[g].swap(1, 2);
                }
                queue.push_back(g);
            }
        }
        n_comp += 1;
    }
    // Outward per component: a component enclosing negative volume is turned around.
    let mut volume = vec![0.0; n_comp as usize];
    for (t, &c) in tris.iter().zip(&component) {
        let [a, b, d] = t.map(|i| vertices[i as usize]);
        volume[c as usize] += a.dot(&b.cross(&d)) / 6.0;
    }
    for (t, &c) in tris.iter_mut().zip(&component) {
        if volume[c as usize] < 0.0 {
            t.swap(1, 2);
        }
    }
    let corners = |t: &[u32; 3]| t.map(|i| vertices[i as usize]);
    let tree = WindingTree::new(tris.iter().map(corners).collect());
    // Keep the faces with inside behind and outside in front (turned around if reversed).
    let mut kept = Vec::with_capacity(tris.len());
    let (mut area_all, mut area_kept) = (0.0, 0.0);
    for (t, original) in tris.iter().zip(&input) {
        let [a, b, c] = corners(t);
        let cross = (b - a).cross(&(c - a));
        let area = 0.5 * cross.norm();
        area_all += area;
        let n = cross.normalize();
        let perimeter = (b - a).norm() + (c - b).norm() + (a - c).norm();
        let delta = (0.25 * 2.0 * area / perimeter).clamp(1e-7 * size, 1e-3 * size);
        let centroid = (a + b + c) / 3.0;
        let back = tree.winding_number(&(centroid - n * delta)) > 0.5;
        let front = tree.winding_number(&(centroid + n * delta)) > 0.5;
        let face = match (back, front) {
            (true, false) => *t,
            (false, true) => [t[0], t[2], t[1]],
            _ => {
                report.dropped_faces += 1;
                continue;
            }
        };
        if face != *original {
            report.reoriented_faces += 1;
        }
        kept.push(face);
        area_kept += area;
    }
    if area_kept < MIN_SEPARATING_AREA * area_all {
        return Err(bad(format!(
            "not a solid: only {:.0}% of the surface area separates inside from outside \
             (a triangle soup, an open sheet or a self-intersecting surface)",
            100.0 * area_kept / area_all.max(f64::MIN_POSITIVE)
        )));
    }
    let enclosed: f64 = kept
        .iter()
        .map(|t| {
            let [a, b, c] = corners(t);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum();
    if enclosed <= size * size * size * 1e-6 {
        return Err(bad(format!(
            "degenerate: the repaired surface encloses no volume ({enclosed:.3e} m^3)"
        )));
    }
    report.faces = kept.len();
    let tree = WindingTree::new(kept.iter().map(corners).collect());
    Ok((
        TriMesh::index(vertices, kept, Some(tree)).map_err(bad)?,
        report,
    ))
}

/// An icosphere: the icosahedron subdivided `levels` times, projected onto a sphere.
pub fn icosphere(radius: f64, levels: usize) -> MeshData {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<Vector3<f64>> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| Vector3::new(x, y, z).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        let mut midpoint = |a: u32, b: u32, v: &mut Vec<Vector3<f64>>| -> u32 {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                v.push(((v[a as usize] + v[b as usize]) / 2.0).normalize());
                (v.len() - 1) as u32
            })
        };
        for [a, b, c] in f {
            let ab = midpoint(a, b, &mut v);
            let bc = midpoint(b, c, &mut v);
            let ca = midpoint(c, a, &mut v);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    (v.into_iter().map(|p| p * radius).collect(), f)
}
