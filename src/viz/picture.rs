//! What a picture shows: the table, the placed objects and the posed hand's collision
//! geometry, each a world-frame triangle mesh with a colour. Built from a hand model, a hand
//! state and a [`Scene`], so any hand and object the pipeline accepts can be drawn.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::{Matrix3, Vector3};

use super::mesh::{Mesh, primitive_mesh, sdf_mesh};
use crate::hand::HandModel;
use crate::object::ObjectModel;
use crate::scene::Scene;

/// What a part is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PartKind {
    /// The table top (z = 0).
    Table,
    /// The object in this slot of the placement.
    Object(usize),
    /// This link of the hand.
    Hand(usize),
}

/// One coloured mesh of a picture.
#[derive(Debug, Clone)]
pub struct Part {
    /// What it is.
    pub kind: PartKind,
    /// Its name (the object's or the link's).
    pub name: String,
    /// The surface, world frame.
    pub mesh: Mesh,
    /// Linear RGB in 0..1.
    pub color: [f64; 3],
    /// Strength of the specular highlight.
    pub shine: f64,
}

/// A scene to draw.
#[derive(Debug, Clone, Default)]
pub struct Picture {
    /// Its parts; rendered images refer to them by index.
    pub parts: Vec<Part>,
}

/// Object colours by slot (linear RGB).
const OBJECT_COLORS: [[f64; 3]; 5] = [
    [0.80, 0.32, 0.08],
    [0.06, 0.45, 0.55],
    [0.55, 0.25, 0.62],
    [0.78, 0.62, 0.06],
    [0.20, 0.55, 0.18],
];

const HAND_COLOR: [f64; 3] = [0.50, 0.53, 0.58];
const TABLE_COLOR: [f64; 3] = [0.78, 0.74, 0.68];

impl Picture {
    /// The objects of `scene` on the table, without a hand.
    pub fn of_scene(scene: &Scene) -> Picture {
        let mut parts = Vec::new();
        for (slot, b) in scene.bodies.iter().enumerate() {
            let mesh =
                object_mesh(&b.model).transformed(b.rot.to_rotation_matrix().matrix(), &b.pos);
            parts.push(Part {
                kind: PartKind::Object(slot),
                name: b.model.def.name.clone(),
                mesh,
                color: OBJECT_COLORS[slot % OBJECT_COLORS.len()],
                shine: 0.25,
            });
        }
        let mut p = Picture { parts };
        p.add_table();
        p
    }

    /// The objects of `scene` and the hand `model` posed at `state` ([p, rot6d, q]).
    pub fn of_grasp(model: &HandModel, state: &[f64], scene: &Scene) -> Picture {
        let mut p = Picture::of_scene(scene);
        p.parts.retain(|x| x.kind != PartKind::Table);
        p.add_hand(model, state);
        p.add_table();
        p
    }

    /// Adds the hand `model` posed at `state`: one part per link with geometry.
    pub fn add_hand(&mut self, model: &HandModel, state: &[f64]) {
        let mut ws = model.workspace();
        model.forward(state, &mut ws);
        for (l, link) in model.links.iter().enumerate() {
            if link.geometry.is_empty() {
                continue;
            }
            let mut local = Mesh::default();
            for g in &link.geometry {
                local.append(&primitive_mesh(g));
            }
            self.parts.push(Part {
                kind: PartKind::Hand(l),
                name: link.name.clone(),
                mesh: local.transformed(&ws.rot[l], &ws.pos[l]),
                color: HAND_COLOR,
                shine: 0.35,
            });
        }
    }

    /// The same picture without the hand.
    pub fn without_hand(&self) -> Picture {
        Picture {
            parts: self
                .parts
                .iter()
                .filter(|p| !matches!(p.kind, PartKind::Hand(_)))
                .cloned()
                .collect(),
        }
    }

    /// Replaces the table by a square under everything else, 8 cm larger on each side.
    fn add_table(&mut self) {
        self.parts.retain(|p| p.kind != PartKind::Table);
        let (lo, hi) = self.bounds(false);
        let c = (lo + hi) / 2.0;
        let half = ((hi.x - lo.x).max(hi.y - lo.y) / 2.0 + 0.08).max(0.15);
        let mut mesh = Mesh::default();
        let n = [0.0, 0.0, 1.0];
        for (dx, dy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            mesh.positions
                .push([(c.x + dx * half) as f32, (c.y + dy * half) as f32, 0.0]);
            mesh.normals.push(n);
        }
        mesh.triangles = vec![[0, 1, 2], [0, 2, 3]];
        self.parts.push(Part {
            kind: PartKind::Table,
            name: "table".into(),
            mesh,
            color: TABLE_COLOR,
            shine: 0.0,
        });
    }

    /// The box around every part (`with_table`) or around all but the table.
    pub fn bounds(&self, with_table: bool) -> (Vector3<f64>, Vector3<f64>) {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in &self.parts {
            if !with_table && p.kind == PartKind::Table || p.mesh.positions.is_empty() {
                continue;
            }
            let (a, b) = p.mesh.bounds();
            for k in 0..3 {
                lo[k] = lo[k].min(f64::from(a[k]));
                hi[k] = hi[k].max(f64::from(b[k]));
            }
        }
        if lo.x > hi.x {
            return (Vector3::zeros(), Vector3::zeros());
        }
        (lo, hi)
    }

    /// The parts of one kind's bounds, e.g. every hand link's.
    pub fn bounds_of(&self, keep: impl Fn(PartKind) -> bool) -> (Vector3<f64>, Vector3<f64>) {
        let sub = Picture {
            parts: self
                .parts
                .iter()
                .filter(|p| keep(p.kind))
                .cloned()
                .collect(),
        };
        sub.bounds(true)
    }

    /// A sphere around the parts (centre of the bounding box, half its diagonal).
    pub fn bounding_sphere(&self, with_table: bool) -> (Vector3<f64>, f64) {
        let (lo, hi) = self.bounds(with_table);
        ((lo + hi) / 2.0, ((hi - lo) / 2.0).norm())
    }

    /// Triangles over all parts.
    pub fn triangles(&self) -> usize {
        self.parts.iter().map(|p| p.mesh.triangles.len()).sum()
    }
}

/// Cells across an object's bounding diameter when its surface is extracted.
const OBJECT_CELLS: f64 = 56.0;

/// The surface of an object in its own frame, extracted once per process per object.
pub fn object_mesh(model: &Arc<ObjectModel>) -> Arc<Mesh> {
    type Cache = Mutex<HashMap<usize, (Arc<ObjectModel>, Arc<Mesh>)>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let key = Arc::as_ptr(model) as usize;
    if let Some((_, m)) = cache.lock().expect("not poisoned").get(&key) {
        return m.clone();
    }
    let r = model.radius.max(1e-3);
    let cell = (2.0 * r / OBJECT_CELLS).max(5e-4);
    let margin = Vector3::repeat(r + 2.0 * cell);
    let mesh = Arc::new(sdf_mesh(
        &|p| model.sdf.eval(p),
        model.centre - margin,
        model.centre + margin,
        cell,
    ));
    // Keeping the model alive keeps its address from being reused by another object.
    cache
        .lock()
        .expect("not poisoned")
        .insert(key, (model.clone(), mesh.clone()));
    mesh
}

/// The rotation of a hand state's root (its 6-D rotation).
pub fn root_rotation(state: &[f64]) -> Matrix3<f64> {
    crate::hand::rot6d_to_matrix(&state[3..9])
}
