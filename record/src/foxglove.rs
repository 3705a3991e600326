//! Channels that standard tools display, derived from the wire messages as they are
//! recorded: JSON messages with JSON-schema schemas.
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `/scene` | `foxglove.SceneUpdate` | `sim/state` (with the latest `sim/scene`) |
//! | `/poses` | `foxglove.FrameTransforms` | `sim/state` and `mocap/*/pose` |
//! | `/robot/<id>/status` | `hcswarm.Status` | `robot/<id>/status` |
//!
//! The scene is in frame `arena` (metres, z up): each robot a cylinder with an arrow for
//! its heading and a text label, the prey a sphere, Navigation's target a flat cylinder,
//! obstacles cubes or cylinders. Each robot also gets a frame of its own (`<id>`, and
//! `prey`) in `/poses`, so Foxglove's 3D panel can follow one. The status messages are
//! flat (numbers at the top level) so the Plot panel charts them by path, e.g.
//! `/robot/robot-0/status.total_p99_ms`.

use hcswarm_core::{Obstacle, PoseExt, PoseMsg, SceneMsg, SimStateMsg, StatusMsg, WireMessage};
use serde_json::{Value, json};

/// The message encoding of the derived channels.
pub const JSON_ENCODING: &str = "json";
/// The schema encoding of the derived channels.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// The frame every scene entity and transform is relative to.
pub const ARENA_FRAME: &str = "arena";

/// A derived message: its topic, schema name and JSON body.
#[derive(Clone, Debug, PartialEq)]
pub struct Derived {
    pub topic: String,
    pub schema: &'static str,
    pub json: Vec<u8>,
}

/// The JSON schema of the derived channels' schema `name`.
pub fn schema(name: &str) -> Option<&'static str> {
    match name {
        "foxglove.SceneUpdate" => Some(SCENE_UPDATE_SCHEMA),
        "foxglove.FrameTransforms" => Some(FRAME_TRANSFORMS_SCHEMA),
        "hcswarm.Status" => Some(STATUS_SCHEMA),
        _ => None,
    }
}

/// Turns the wire messages of a swarm into the derived channels' messages.
#[derive(Debug, Default)]
pub struct Deriver {
    scene: Option<SceneMsg>,
}

fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn pose_json(x: f32, y: f32, z: f32, heading: f32) -> Value {
    let (s, c) = (heading * 0.5).sin_cos();
    json!({
        "position": { "x": x, "y": y, "z": z },
        "orientation": { "x": 0.0, "y": 0.0, "z": s, "w": c },
    })
}

fn colour(r: f32, g: f32, b: f32, a: f32) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
}

fn entity(id: &str, stamp: u64) -> serde_json::Map<String, Value> {
    let mut e = serde_json::Map::new();
    e.insert("timestamp".into(), time(stamp));
    e.insert("frame_id".into(), ARENA_FRAME.into());
    e.insert("id".into(), id.into());
    // Zero: until replaced by the entity of the same id in the next update.
    e.insert("lifetime".into(), time(0));
    e.insert("frame_locked".into(), false.into());
    e.insert("metadata".into(), json!([]));
    for list in [
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ] {
        e.insert(list.into(), json!([]));
    }
    e
}

fn transform(stamp: u64, child: &str, x: f32, y: f32, heading: f32) -> Value {
    let (s, c) = (heading * 0.5).sin_cos();
    json!({
        "timestamp": time(stamp),
        "parent_frame_id": ARENA_FRAME,
        "child_frame_id": child,
        "translation": { "x": x, "y": y, "z": 0.0 },
        "rotation": { "x": 0.0, "y": 0.0, "z": s, "w": c },
    })
}

impl Deriver {
    /// The derived messages of the wire message `payload` recorded under `key`
    /// (none for keys that have no derived channel or payloads that do not
    /// decode: the raw channel keeps them anyway).
    pub fn derive(&mut self, key: &str, payload: &[u8]) -> Vec<Derived> {
        let mut out = Vec::new();
        if key.ends_with("/sim/scene") {
            if let Ok(scene) = SceneMsg::from_bytes(payload) {
                self.scene = Some(scene);
            }
        } else if key.ends_with("/sim/state") {
            if let Ok(state) = SimStateMsg::from_bytes(payload) {
                out.push(self.scene_update(&state));
                let transforms: Vec<Value> = state
                    .robots
                    .iter()
                    .zip(&state.poses)
                    .map(|(id, p)| {
                        let at = p.position();
                        transform(state.stamp_ns, id, at.x, at.y, p.heading())
                    })
                    .chain(
                        state
                            .prey
                            .map(|p| transform(state.stamp_ns, "prey", p.x, p.y, 0.0)),
                    )
                    .collect();
                out.push(frame_transforms(transforms));
            }
        } else if key.contains("/mocap/") && key.ends_with("/pose") {
            if let Ok(pose) = PoseMsg::from_bytes(payload) {
                let at = pose.pose.position();
                out.push(frame_transforms(vec![transform(
                    pose.stamp_ns,
                    &pose.body,
                    at.x,
                    at.y,
                    pose.pose.heading(),
                )]));
            }
        } else if key.ends_with("/status")
            && let Ok(status) = StatusMsg::from_bytes(payload)
        {
            let mut body = json!({
                "robot": status.robot,
                "mode": match status.mode {
                    hcswarm_core::RobotMode::Running => "running",
                    hcswarm_core::RobotMode::Stopped => "stopped",
                },
                "running": u8::from(status.mode == hcswarm_core::RobotMode::Running),
                "reason": status.reason.clone().unwrap_or_default(),
                "ticks": status.ticks,
                "interventions": status.interventions,
                "dropped": status.dropped,
                "stopped_ticks": status.stopped_ticks,
            });
            for stage in &status.latency {
                body[format!("{}_p50_ms", stage.stage)] = json!(stage.p50_us / 1000.0);
                body[format!("{}_p99_ms", stage.stage)] = json!(stage.p99_us / 1000.0);
                body[format!("{}_max_ms", stage.stage)] = json!(stage.max_us / 1000.0);
            }
            out.push(Derived {
                topic: format!("/robot/{}/status", status.robot),
                schema: "hcswarm.Status",
                json: serde_json::to_vec(&body).expect("JSON serialises"),
            });
        }
        out
    }

    fn scene_update(&self, state: &SimStateMsg) -> Derived {
        let stamp = state.stamp_ns;
        let radius = self.scene.as_ref().map_or(0.037, |s| s.robot_radius);
        let mut entities = Vec::new();
        for (id, p) in state.robots.iter().zip(&state.poses) {
            let at = p.position();
            let heading = p.heading();
            let late = state.late_robots.contains(id);
            let mut e = entity(id, stamp);
            e.insert(
                "cylinders".into(),
                json!([{
                    "pose": pose_json(at.x, at.y, 0.025, heading),
                    "size": { "x": 2.0 * radius, "y": 2.0 * radius, "z": 0.05 },
                    "bottom_scale": 1.0, "top_scale": 1.0,
                    "color": if late { colour(0.8, 0.1, 0.1, 1.0) } else { colour(0.26, 0.39, 0.85, 1.0) },
                }]),
            );
            e.insert(
                "arrows".into(),
                json!([{
                    "pose": pose_json(at.x, at.y, 0.055, heading),
                    "shaft_length": radius, "shaft_diameter": 0.008,
                    "head_length": 0.02, "head_diameter": 0.02,
                    "color": colour(1.0, 1.0, 1.0, 1.0),
                }]),
            );
            e.insert(
                "texts".into(),
                json!([{
                    "pose": pose_json(at.x, at.y, 0.1, 0.0),
                    "billboard": true, "font_size": 12.0, "scale_invariant": true,
                    "color": colour(0.1, 0.1, 0.1, 1.0), "text": id,
                }]),
            );
            entities.push(Value::Object(e));
        }
        if let Some(p) = state.prey {
            let mut e = entity("prey", stamp);
            e.insert(
                "spheres".into(),
                json!([{
                    "pose": pose_json(p.x, p.y, 0.03, 0.0),
                    "size": { "x": 0.06, "y": 0.06, "z": 0.06 },
                    "color": colour(0.9, 0.1, 0.3, 1.0),
                }]),
            );
            entities.push(Value::Object(e));
        }
        if let Some(t) = state.target {
            let mut e = entity("target", stamp);
            e.insert(
                "cylinders".into(),
                json!([{
                    "pose": pose_json(t.centre.x, t.centre.y, 0.001, 0.0),
                    "size": { "x": 2.0 * t.radius, "y": 2.0 * t.radius, "z": 0.002 },
                    "bottom_scale": 1.0, "top_scale": 1.0,
                    "color": colour(0.24, 0.7, 0.3, 0.35),
                }]),
            );
            entities.push(Value::Object(e));
        }
        if let Some(scene) = &self.scene {
            let mut arena = entity("arena", stamp);
            let h = scene.half_extent;
            let corners = [[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]];
            arena.insert(
                "lines".into(),
                json!([{
                    "type": 0, "pose": pose_json(0.0, 0.0, 0.0, 0.0), "thickness": 0.01,
                    "scale_invariant": false,
                    "points": corners.iter().map(|[x, y]| json!({ "x": x, "y": y, "z": 0.0 })).collect::<Vec<_>>(),
                    "color": colour(0.2, 0.2, 0.2, 1.0), "colors": [], "indices": [],
                }]),
            );
            let mut cubes = Vec::new();
            let mut cylinders = Vec::new();
            for o in &scene.obstacles {
                match *o {
                    Obstacle::Box {
                        centre,
                        half_extents,
                    } => cubes.push(json!({
                        "pose": pose_json(centre.x, centre.y, 0.05, 0.0),
                        "size": { "x": 2.0 * half_extents.x, "y": 2.0 * half_extents.y, "z": 0.1 },
                        "color": colour(0.45, 0.45, 0.45, 1.0),
                    })),
                    Obstacle::Circle { centre, radius } => cylinders.push(json!({
                        "pose": pose_json(centre.x, centre.y, 0.05, 0.0),
                        "size": { "x": 2.0 * radius, "y": 2.0 * radius, "z": 0.1 },
                        "bottom_scale": 1.0, "top_scale": 1.0,
                        "color": colour(0.45, 0.45, 0.45, 1.0),
                    })),
                }
            }
            arena.insert("cubes".into(), Value::Array(cubes));
            arena.insert("cylinders".into(), Value::Array(cylinders));
            entities.push(Value::Object(arena));
        }
        Derived {
            topic: "/scene".into(),
            schema: "foxglove.SceneUpdate",
            json: serde_json::to_vec(&json!({ "deletions": [], "entities": entities }))
                .expect("JSON serialises"),
        }
    }
}

fn frame_transforms(transforms: Vec<Value>) -> Derived {
    Derived {
        topic: "/poses".into(),
        schema: "foxglove.FrameTransforms",
        json: serde_json::to_vec(&json!({ "transforms": transforms })).expect("JSON serialises"),
    }
}

// The schemas, written for these channels: what the messages above hold, in the field
// names and types of Foxglove's schemas of the same name.
const SCENE_UPDATE_SCHEMA: &str = r##"{
  "title": "foxglove.SceneUpdate",
  "type": "object",
  "$defs": {
    "time": { "type": "object", "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer" } } },
    "vector3": { "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } },
    "quaternion": { "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } },
    "pose": { "type": "object", "properties": { "position": { "$ref": "#/$defs/vector3" }, "orientation": { "$ref": "#/$defs/quaternion" } } },
    "color": { "type": "object", "properties": { "r": { "type": "number" }, "g": { "type": "number" }, "b": { "type": "number" }, "a": { "type": "number" } } },
    "arrow": { "type": "object", "properties": { "pose": { "$ref": "#/$defs/pose" }, "shaft_length": { "type": "number" }, "shaft_diameter": { "type": "number" }, "head_length": { "type": "number" }, "head_diameter": { "type": "number" }, "color": { "$ref": "#/$defs/color" } } },
    "cube": { "type": "object", "properties": { "pose": { "$ref": "#/$defs/pose" }, "size": { "$ref": "#/$defs/vector3" }, "color": { "$ref": "#/$defs/color" } } },
    "sphere": { "type": "object", "properties": { "pose": { "$ref": "#/$defs/pose" }, "size": { "$ref": "#/$defs/vector3" }, "color": { "$ref": "#/$defs/color" } } },
    "cylinder": { "type": "object", "properties": { "pose": { "$ref": "#/$defs/pose" }, "size": { "$ref": "#/$defs/vector3" }, "bottom_scale": { "type": "number" }, "top_scale": { "type": "number" }, "color": { "$ref": "#/$defs/color" } } },
    "line": { "type": "object", "properties": { "type": { "type": "integer" }, "pose": { "$ref": "#/$defs/pose" }, "thickness": { "type": "number" }, "scale_invariant": { "type": "boolean" }, "points": { "type": "array", "items": { "$ref": "#/$defs/vector3" } }, "color": { "$ref": "#/$defs/color" }, "colors": { "type": "array", "items": { "$ref": "#/$defs/color" } }, "indices": { "type": "array", "items": { "type": "integer" } } } },
    "text": { "type": "object", "properties": { "pose": { "$ref": "#/$defs/pose" }, "billboard": { "type": "boolean" }, "font_size": { "type": "number" }, "scale_invariant": { "type": "boolean" }, "color": { "$ref": "#/$defs/color" }, "text": { "type": "string" } } },
    "entity": { "type": "object", "properties": {
      "timestamp": { "$ref": "#/$defs/time" }, "frame_id": { "type": "string" }, "id": { "type": "string" },
      "lifetime": { "$ref": "#/$defs/time" }, "frame_locked": { "type": "boolean" },
      "metadata": { "type": "array", "items": { "type": "object", "properties": { "key": { "type": "string" }, "value": { "type": "string" } } } },
      "arrows": { "type": "array", "items": { "$ref": "#/$defs/arrow" } },
      "cubes": { "type": "array", "items": { "$ref": "#/$defs/cube" } },
      "spheres": { "type": "array", "items": { "$ref": "#/$defs/sphere" } },
      "cylinders": { "type": "array", "items": { "$ref": "#/$defs/cylinder" } },
      "lines": { "type": "array", "items": { "$ref": "#/$defs/line" } },
      "triangles": { "type": "array", "items": { "type": "object" } },
      "texts": { "type": "array", "items": { "$ref": "#/$defs/text" } },
      "models": { "type": "array", "items": { "type": "object" } } } }
  },
  "properties": {
    "deletions": { "type": "array", "items": { "type": "object", "properties": { "timestamp": { "$ref": "#/$defs/time" }, "type": { "type": "integer" }, "id": { "type": "string" } } } },
    "entities": { "type": "array", "items": { "$ref": "#/$defs/entity" } }
  }
}"##;

const FRAME_TRANSFORMS_SCHEMA: &str = r##"{
  "title": "foxglove.FrameTransforms",
  "type": "object",
  "properties": {
    "transforms": { "type": "array", "items": { "type": "object", "properties": {
      "timestamp": { "type": "object", "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer" } } },
      "parent_frame_id": { "type": "string" },
      "child_frame_id": { "type": "string" },
      "translation": { "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } },
      "rotation": { "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } }
    } } }
  }
}"##;

const STATUS_SCHEMA: &str = r##"{
  "title": "hcswarm.Status",
  "description": "A runtime's status, flat for plotting; <stage>_p50_ms, <stage>_p99_ms and <stage>_max_ms for each stage of the control loop (sense, policy, filter, actuate, total).",
  "type": "object",
  "properties": {
    "robot": { "type": "string" },
    "mode": { "type": "string", "enum": ["running", "stopped"] },
    "running": { "type": "integer" },
    "reason": { "type": "string" },
    "ticks": { "type": "integer" },
    "interventions": { "type": "integer" },
    "dropped": { "type": "integer" },
    "stopped_ticks": { "type": "integer" }
  },
  "additionalProperties": { "type": "number" }
}"##;

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::{RobotMode, StageLatency, WIRE_VERSION, pose};

    #[test]
    fn schemas_are_json_and_every_derived_message_has_one() {
        for name in [
            "foxglove.SceneUpdate",
            "foxglove.FrameTransforms",
            "hcswarm.Status",
        ] {
            let s: Value = serde_json::from_str(schema(name).unwrap()).unwrap();
            assert_eq!(s["title"], name);
        }
        let mut d = Deriver::default();
        let state = SimStateMsg {
            wire: WIRE_VERSION,
            episode: 0,
            step: 1,
            stamp_ns: 3_000_000_001,
            robots: vec!["r0".into()],
            poses: vec![pose(0.5, -0.5, std::f32::consts::FRAC_PI_2)],
            prey: Some(hcswarm_core::Point::new(0.1, 0.2)),
            target: None,
            robot_contacts: 0,
            obstacle_contacts: 0,
            late_robots: vec![],
        };
        let out = d.derive("hcswarm/s/sim/state", &state.to_bytes());
        assert_eq!(out.len(), 2);
        let scene: Value = serde_json::from_slice(&out[0].json).unwrap();
        assert_eq!(scene["entities"].as_array().unwrap().len(), 2);
        let robot = &scene["entities"][0];
        assert_eq!(robot["timestamp"], json!({"sec": 3, "nsec": 1}));
        assert_eq!(robot["cylinders"][0]["pose"]["position"]["x"], 0.5);
        // A quarter turn about z.
        let w = robot["cylinders"][0]["pose"]["orientation"]["w"]
            .as_f64()
            .unwrap();
        assert!((w - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        let poses: Value = serde_json::from_slice(&out[1].json).unwrap();
        assert_eq!(poses["transforms"][1]["child_frame_id"], "prey");
        for o in &out {
            assert!(schema(o.schema).is_some());
        }

        let status = StatusMsg {
            wire: WIRE_VERSION,
            robot: "r0".into(),
            stamp_ns: 0,
            mode: RobotMode::Running,
            reason: None,
            ticks: 7,
            interventions: 1,
            dropped: 0,
            stopped_ticks: 0,
            latency: vec![StageLatency {
                stage: "total".into(),
                count: 7,
                p50_us: 2000.0,
                p99_us: 5000.0,
                max_us: 6000.0,
            }],
        };
        let out = d.derive("hcswarm/s/robot/r0/status", &status.to_bytes());
        assert_eq!(out[0].topic, "/robot/r0/status");
        let body: Value = serde_json::from_slice(&out[0].json).unwrap();
        assert_eq!(body["total_p99_ms"], 5.0);
        assert_eq!(body["running"], 1);
        assert!(d.derive("hcswarm/s/robot/r0/obs", b"x").is_empty());
    }
}
