//! The recording's channels and their JSON messages, in the schemas Foxglove reads.
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/can/frames` | `ganglion.CanFrame` | every frame on the bus: id, extended, FD, data bytes |
//! | `/tf` | `foxglove.FrameTransforms` | `world` → `base` (the hexapod's body, the snake's centroid and heading) |
//! | `/world/scene` | `foxglove.SceneUpdate` | the ground and the pegs, once |
//! | `/robot/scene` | `foxglove.SceneUpdate` | the robot's bodies after each tick (world frame) |
//! | `/robot/state` | `ganglion.RobotState` | base pose, joint angles and torques, contacts: for plots |
//! | `/log` | `foxglove.Log` | what the command printed, warnings |
//!
//! Messages are JSON (`message_encoding = "json"`) with JSON Schemas (`jsonschema`), written
//! here for the fields we send. The `foxglove.*` ones follow Foxglove's published message
//! schemas of the same names (field names and nesting), which is what its panels look for.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use ganglion_hil_sim::view::{Rgba, Shape, Snapshot};
use serde_json::{json, Value};

use super::Record;

/// The time of a record, ns.
pub fn time_of(r: &Record) -> u64 {
    match r {
        Record::Frame { t_ns, .. }
        | Record::Scene { t_ns, .. }
        | Record::Robot { t_ns, .. }
        | Record::Log { t_ns, .. } => *t_ns,
    }
}

fn stamp(t_ns: u64) -> Value {
    json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

fn vec3(v: [f64; 3]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

fn quat(q: [f64; 4]) -> Value {
    json!({"x": q[0], "y": q[1], "z": q[2], "w": q[3]})
}

fn color(c: Rgba) -> Value {
    json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]})
}

fn pose(p: [f64; 3], q: [f64; 4]) -> Value {
    json!({"position": vec3(p), "orientation": quat(q)})
}

const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// A `foxglove.SceneUpdate` with one entity `id` in the world frame made of `shapes`.
pub fn scene_update(t_ns: u64, id: &str, shapes: &[Shape]) -> Value {
    let (mut cubes, mut spheres, mut cylinders, mut lines, mut triangles) =
        (vec![], vec![], vec![], vec![], vec![]);
    for s in shapes {
        match s {
            Shape::Cube {
                center,
                rotation,
                size,
                color: c,
            } => cubes.push(json!({
                "pose": pose(*center, *rotation), "size": vec3(*size), "color": color(*c)
            })),
            Shape::Sphere {
                center,
                radius,
                color: c,
            } => {
                let d = 2.0 * radius;
                spheres.push(json!({
                    "pose": pose(*center, IDENTITY), "size": vec3([d, d, d]), "color": color(*c)
                }))
            }
            Shape::Cylinder {
                center,
                radius,
                height,
                color: c,
            } => {
                let d = 2.0 * radius;
                cylinders.push(json!({
                    "pose": pose(*center, IDENTITY), "size": vec3([d, d, *height]),
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color(*c)
                }))
            }
            Shape::Line {
                points,
                width,
                color: c,
            } => lines.push(json!({
                "type": 0, // LINE_STRIP
                "pose": pose([0.0; 3], IDENTITY),
                "thickness": width,
                "scale_invariant": false,
                "points": points.iter().map(|p| vec3(*p)).collect::<Vec<_>>(),
                "color": color(*c),
                "colors": [],
                "indices": [],
            })),
            Shape::Triangles { points, color: c } => triangles.push(json!({
                "pose": pose([0.0; 3], IDENTITY),
                "points": points.iter().map(|p| vec3(*p)).collect::<Vec<_>>(),
                "color": color(*c),
                "colors": [],
                "indices": [],
            })),
        }
    }
    json!({
        "deletions": [],
        "entities": [{
            "timestamp": stamp(t_ns),
            "frame_id": "world",
            "id": id,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": false,
            "metadata": [],
            "arrows": [], "cubes": cubes, "spheres": spheres, "cylinders": cylinders,
            "lines": lines, "triangles": triangles, "texts": [], "models": [],
        }]
    })
}

fn frame_json(t_ns: u64, f: &ganglion_protocol::frame::Frame) -> Value {
    json!({
        "timestamp": stamp(t_ns),
        "id": f.id().raw(),
        "extended": f.id().is_extended(),
        "fd": f.is_fd(),
        "data": f.data(),
    })
}

fn robot_state(t_ns: u64, s: &Snapshot) -> Value {
    json!({
        "timestamp": stamp(t_ns),
        "position": vec3(s.position),
        "rotation": quat(s.rotation),
        "joints": s.joint_names.iter().zip(&s.angles).zip(&s.torques)
            .map(|((n, a), t)| json!({"name": n, "position": a, "effort": t}))
            .collect::<Vec<_>>(),
        "contacts": s.contacts.iter()
            .map(|(n, down)| json!({"name": n, "down": down}))
            .collect::<Vec<_>>(),
    })
}

fn transforms(t_ns: u64, s: &Snapshot) -> Value {
    json!({"transforms": [{
        "timestamp": stamp(t_ns),
        "parent_frame_id": "world",
        "child_frame_id": "base",
        "translation": vec3(s.position),
        "rotation": quat(s.rotation),
    }]})
}

fn log_json(t_ns: u64, level: u8, message: &str) -> Value {
    json!({
        "timestamp": stamp(t_ns), "level": level, "message": message,
        "name": "ganglion", "file": "", "line": 0
    })
}

// ------------------------------------------------------------------------------- schemas

fn obj(props: Value) -> Value {
    json!({"type": "object", "properties": props})
}

fn time_schema() -> Value {
    obj(json!({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}))
}

fn vec3_schema() -> Value {
    obj(json!({"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}))
}

fn quat_schema() -> Value {
    obj(json!({"x": {"type": "number"}, "y": {"type": "number"},
               "z": {"type": "number"}, "w": {"type": "number"}}))
}

fn color_schema() -> Value {
    obj(json!({"r": {"type": "number"}, "g": {"type": "number"},
               "b": {"type": "number"}, "a": {"type": "number"}}))
}

fn pose_schema() -> Value {
    obj(json!({"position": vec3_schema(), "orientation": quat_schema()}))
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

fn scene_schema() -> Value {
    let points = array(vec3_schema());
    let colors = array(color_schema());
    let indices = array(json!({"type": "integer"}));
    let solid = |extra: Value| {
        let mut p = json!({"pose": pose_schema(), "size": vec3_schema(), "color": color_schema()});
        if let (Some(m), Some(e)) = (p.as_object_mut(), extra.as_object()) {
            m.extend(e.clone());
        }
        obj(p)
    };
    let entity = obj(json!({
        "timestamp": time_schema(),
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": obj(json!({"sec": {"type": "integer"}, "nsec": {"type": "integer"}})),
        "frame_locked": {"type": "boolean"},
        "metadata": array(obj(json!({"key": {"type": "string"}, "value": {"type": "string"}}))),
        "arrows": array(obj(json!({}))),
        "cubes": array(solid(json!({}))),
        "spheres": array(solid(json!({}))),
        "cylinders": array(solid(json!({"bottom_scale": {"type": "number"},
                                        "top_scale": {"type": "number"}}))),
        "lines": array(obj(json!({
            "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
            "pose": pose_schema(), "thickness": {"type": "number"},
            "scale_invariant": {"type": "boolean"}, "points": points.clone(),
            "color": color_schema(), "colors": colors.clone(), "indices": indices.clone(),
        }))),
        "triangles": array(obj(json!({
            "pose": pose_schema(), "points": points, "color": color_schema(),
            "colors": colors, "indices": indices,
        }))),
        "texts": array(obj(json!({}))),
        "models": array(obj(json!({}))),
    }));
    obj(json!({
        "deletions": array(obj(json!({"timestamp": time_schema(), "type": {"type": "integer"},
                                      "id": {"type": "string"}}))),
        "entities": array(entity),
    }))
}

fn transforms_schema() -> Value {
    obj(json!({"transforms": array(obj(json!({
        "timestamp": time_schema(),
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": vec3_schema(),
        "rotation": quat_schema(),
    })))}))
}

fn log_schema() -> Value {
    obj(json!({
        "timestamp": time_schema(),
        "level": {"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer"},
    }))
}

fn frame_schema() -> Value {
    obj(json!({
        "timestamp": time_schema(),
        "id": {"type": "integer", "description": "11- or 29-bit identifier"},
        "extended": {"type": "boolean"},
        "fd": {"type": "boolean"},
        "data": array(json!({"type": "integer", "minimum": 0, "maximum": 255})),
    }))
}

fn robot_state_schema() -> Value {
    obj(json!({
        "timestamp": time_schema(),
        "position": vec3_schema(),
        "rotation": quat_schema(),
        "joints": array(obj(json!({"name": {"type": "string"},
                                   "position": {"type": "number", "description": "rad"},
                                   "effort": {"type": "number", "description": "N m"}}))),
        "contacts": array(obj(json!({"name": {"type": "string"}, "down": {"type": "boolean"}}))),
    }))
}

/// The channels: topic, schema name, schema.
fn channels() -> Vec<(&'static str, &'static str, Value)> {
    vec![
        ("/can/frames", "ganglion.CanFrame", frame_schema()),
        ("/tf", "foxglove.FrameTransforms", transforms_schema()),
        ("/world/scene", "foxglove.SceneUpdate", scene_schema()),
        ("/robot/scene", "foxglove.SceneUpdate", scene_schema()),
        ("/robot/state", "ganglion.RobotState", robot_state_schema()),
        ("/log", "foxglove.Log", log_schema()),
    ]
}

/// An MCAP file with the channels above (zstd chunks), counting messages per topic.
pub struct McapOut<W: Write + Seek> {
    w: mcap::Writer<W>,
    ids: BTreeMap<&'static str, u16>,
    counts: BTreeMap<String, u64>,
    seq: u32,
}

impl<W: Write + Seek> McapOut<W> {
    /// Start the file and declare every channel.
    pub fn new(out: W) -> mcap::McapResult<McapOut<W>> {
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .create(out)?;
        let mut ids = BTreeMap::new();
        for (topic, name, schema) in channels() {
            let data = serde_json::to_vec(&schema).unwrap_or_default();
            let sid = w.add_schema(name, "jsonschema", &data)?;
            let cid = w.add_channel(sid, topic, "json", &BTreeMap::new())?;
            ids.insert(topic, cid);
        }
        Ok(McapOut {
            w,
            ids,
            counts: BTreeMap::new(),
            seq: 0,
        })
    }

    fn put(&mut self, topic: &'static str, t_ns: u64, v: &Value) -> mcap::McapResult<()> {
        let Some(&channel_id) = self.ids.get(topic) else {
            return Ok(());
        };
        self.seq = self.seq.wrapping_add(1);
        let data = serde_json::to_vec(v).unwrap_or_default();
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.seq,
                log_time: t_ns,
                publish_time: t_ns,
            },
            &data,
        )?;
        *self.counts.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }

    /// Write one record (a robot snapshot becomes three messages).
    pub fn write(&mut self, r: &Record) -> mcap::McapResult<()> {
        match r {
            Record::Frame { t_ns, frame } => {
                self.put("/can/frames", *t_ns, &frame_json(*t_ns, frame))
            }
            Record::Scene { t_ns, shapes } => {
                self.put("/world/scene", *t_ns, &scene_update(*t_ns, "world", shapes))
            }
            Record::Robot { t_ns, snap } => {
                self.put("/tf", *t_ns, &transforms(*t_ns, snap))?;
                self.put(
                    "/robot/scene",
                    *t_ns,
                    &scene_update(*t_ns, "robot", &snap.shapes),
                )?;
                self.put("/robot/state", *t_ns, &robot_state(*t_ns, snap))
            }
            Record::Log {
                t_ns,
                level,
                message,
            } => self.put("/log", *t_ns, &log_json(*t_ns, *level, message)),
        }
    }

    /// Finish the file (summary, index); the messages per topic, and the output.
    pub fn finish(mut self) -> mcap::McapResult<(BTreeMap<String, u64>, W)> {
        self.w.finish()?;
        Ok((self.counts, self.w.into_inner()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_protocol::frame::{Frame, Id};
    use std::io::Cursor;

    /// What is written reads back with the mcap crate's own reader: every channel with its
    /// schema, the messages in order, and JSON bodies with the fields Foxglove looks for.
    #[test]
    fn a_recording_reads_back() {
        let mut out = McapOut::new(Cursor::new(Vec::new())).unwrap();
        let id = Id::standard(0x123).unwrap();
        out.write(&Record::Frame {
            t_ns: 5,
            frame: Frame::new(id, &[1, 2, 3]).unwrap(),
        })
        .unwrap();
        out.write(&Record::Scene {
            t_ns: 0,
            shapes: vec![Shape::Cylinder {
                center: [1.0, 2.0, 0.05],
                radius: 0.02,
                height: 0.1,
                color: [0.5; 4],
            }],
        })
        .unwrap();
        let snap = Snapshot {
            time_s: 0.02,
            position: [0.0, 0.0, 0.1],
            rotation: IDENTITY,
            joint_names: &["0"],
            angles: vec![0.5],
            torques: vec![0.1],
            contacts: vec![("foot_0", true)],
            shapes: vec![Shape::Line {
                points: vec![[0.0; 3], [0.1, 0.0, 0.0]],
                width: 0.01,
                color: [1.0; 4],
            }],
        };
        out.write(&Record::Robot {
            t_ns: 20_000_000,
            snap: Box::new(snap),
        })
        .unwrap();
        let (counts, cur) = out.finish().unwrap();
        assert_eq!(counts["/can/frames"], 1);
        assert_eq!(counts["/robot/scene"], 1);
        let bytes = cur.into_inner();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        let topics: Vec<&str> = msgs.iter().map(|m| m.channel.topic.as_str()).collect();
        assert_eq!(
            topics,
            [
                "/can/frames",
                "/world/scene",
                "/tf",
                "/robot/scene",
                "/robot/state"
            ]
        );
        for m in &msgs {
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
        }
        let v: Value = serde_json::from_slice(&msgs[0].data).unwrap();
        assert_eq!(
            (v["id"].as_u64(), v["data"][2].as_u64()),
            (Some(0x123), Some(3))
        );
        let v: Value = serde_json::from_slice(&msgs[1].data).unwrap();
        let cyl = &v["entities"][0]["cylinders"][0];
        assert_eq!(cyl["size"]["x"].as_f64(), Some(0.04));
        assert_eq!(cyl["pose"]["position"]["y"].as_f64(), Some(2.0));
        let v: Value = serde_json::from_slice(&msgs[2].data).unwrap();
        assert_eq!(v["transforms"][0]["child_frame_id"], "base");
        assert_eq!(
            v["transforms"][0]["timestamp"]["nsec"].as_u64(),
            Some(20_000_000)
        );
        let v: Value = serde_json::from_slice(&msgs[4].data).unwrap();
        assert_eq!(v["joints"][0]["position"].as_f64(), Some(0.5));
        assert_eq!(v["contacts"][0]["down"], true);
        assert_eq!(msgs[2].log_time, 20_000_000);
    }
}
