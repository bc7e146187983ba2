//! A compiled MuJoCo scene with the indices the rollouts need: where the base, the hand's
//! degrees of freedom and the objects live in `qpos`, and which actuator drives what.

use std::sync::Arc;

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::MjtObjBase;

use crate::hand::HandModel;

/// Errors of the physics layer.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// MuJoCo refused the generated scene.
    #[error("MuJoCo could not compile the scene: {0}")]
    Compile(String),
    /// A name expected in the scene is missing.
    #[error("the scene has no {kind} named {name:?}")]
    Missing {
        /// Joint, body or actuator.
        kind: &'static str,
        /// The name.
        name: String,
    },
}

/// MuJoCo's default warning handler appends to `MUJOCO_LOG.TXT` in the working directory.
/// Rollouts read the per-step warning counters instead (an unstable rollout is recorded as a
/// failure with its reason), so the handler is replaced by one that writes nothing.
fn silence_warnings() {
    unsafe extern "C" fn ignore(_message: *const std::os::raw::c_char) {}
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: set once, before any model of this process is compiled or stepped; MuJoCo
        // only reads the pointer when it raises a warning.
        unsafe { mujoco_rs::mujoco_c::mju_user_warning = Some(ignore) };
    });
}

/// A scene ready to simulate.
pub struct World {
    /// The compiled model (shared: every environment of a learned controller's training
    /// steps its own `MjData` on it).
    pub model: Arc<MjModel>,
    /// Body id of the hand's base (its frame is the hand frame of observations).
    pub base_body: usize,
    /// qpos addresses of the base joints (x, y, z, rx, ry, rz).
    pub base_qpos: [usize; 6],
    /// qpos address of each hand degree of freedom (in `HandModel::dofs` order).
    pub dof_qpos: Vec<usize>,
    /// Body id of each object.
    pub object_body: Vec<usize>,
    /// qpos address of each object's free joint (position then quaternion).
    pub object_qpos: Vec<usize>,
    /// Number of actuators: 6 for the base, then one per hand dof.
    pub n_actuators: usize,
}

impl World {
    /// Compiles `xml` (from [`super::scene_xml`]) for `hand` with `n_objects` objects.
    pub fn new(xml: &str, hand: &HandModel, n_objects: usize) -> Result<World, SimError> {
        silence_warnings();
        let model = MjModel::from_xml_string(xml).map_err(|e| SimError::Compile(e.to_string()))?;
        let joint = |name: &str| -> Result<usize, SimError> {
            let id = model
                .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
                .ok_or_else(|| SimError::Missing {
                    kind: "joint",
                    name: name.to_string(),
                })?;
            Ok(model.jnt_qposadr()[id] as usize)
        };
        let mut base_qpos = [0usize; 6];
        for (k, n) in ["x", "y", "z", "rx", "ry", "rz"].iter().enumerate() {
            base_qpos[k] = joint(&format!("base_{n}"))?;
        }
        let dof_qpos = hand
            .dofs
            .iter()
            .map(|d| joint(&super::mjcf::joint_name(&d.name)))
            .collect::<Result<Vec<_>, _>>()?;
        let mut object_body = Vec::new();
        let mut object_qpos = Vec::new();
        for j in 0..n_objects {
            let name = format!("obj{j}");
            object_body.push(model.name_to_id(MjtObjBase::mjOBJ_BODY, &name).ok_or(
                SimError::Missing {
                    kind: "body",
                    name: name.clone(),
                },
            )?);
            object_qpos.push(joint(&format!("obj{j}_free"))?);
        }
        let n_actuators = model.ffi().nu as usize;
        let base_body =
            model
                .name_to_id(MjtObjBase::mjOBJ_BODY, "wrist")
                .ok_or(SimError::Missing {
                    kind: "body",
                    name: "wrist".into(),
                })?;
        Ok(World {
            model: Arc::new(model),
            base_body,
            base_qpos,
            dof_qpos,
            object_body,
            object_qpos,
            n_actuators,
        })
    }
}
