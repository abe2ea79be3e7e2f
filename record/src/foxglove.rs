//! Foxglove's well-known schemas that fit our data, in their JSON Schema
//! form, with serde structs that match them. Foxglove's 3D and image panels
//! recognise a channel by the schema *name*; the fields follow Foxglove's
//! published schemas (the optional `message_id` and `lineage` left out),
//! plus our `t_s`, the recording side's session clock, which every message
//! of a recording carries.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::schema::{Schema, array, number, object, string};

/// Foxglove's `time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Timestamp {
    /// Whole seconds.
    pub sec: u32,
    /// Nanoseconds, below 10⁹.
    pub nsec: u32,
}

/// `foxglove.Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// A turn of `yaw` rad about z: a planar robot's heading.
    pub fn yaw(yaw: f64) -> Quaternion {
        let (s, c) = (yaw / 2.0).sin_cos();
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

/// `foxglove.Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// A pose on the floor: x, y (m) and heading (rad).
    pub fn planar(x: f64, y: f64, heading: f64) -> Pose {
        Pose {
            position: Vector3 { x, y, z: 0.0 },
            orientation: Quaternion::yaw(heading),
        }
    }
}

/// `foxglove.PoseInFrame`: the robot's pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseInFrame {
    /// Session clock of the recording side (s).
    pub t_s: f64,
    /// When the pose held.
    pub timestamp: Timestamp,
    /// The frame the pose is in (`odom`, `world`).
    pub frame_id: String,
    /// The pose.
    pub pose: Pose,
}

/// `foxglove.LaserScan`: a scan of the sonar ring.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Session clock of the recording side (s).
    pub t_s: f64,
    /// When the scan was taken.
    pub timestamp: Timestamp,
    /// The frame of `pose` (`base_link`).
    pub frame_id: String,
    /// The scan's origin in that frame.
    pub pose: Pose,
    /// Bearing of the first range (rad, counter-clockwise from +x).
    pub start_angle: f64,
    /// Bearing of the last range.
    pub end_angle: f64,
    /// Distances from the origin (m), evenly spaced from start to end angle.
    pub ranges: Vec<f64>,
    /// Intensities (none for sonar).
    pub intensities: Vec<f64>,
}

/// `foxglove.CompressedImage`: a camera frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Session clock of the recording side (s).
    pub t_s: f64,
    /// When the picture was taken.
    pub timestamp: Timestamp,
    /// The camera's frame (`camera`).
    pub frame_id: String,
    /// The encoded picture, base64 (JSON has no bytes).
    pub data: String,
    /// `png`, `jpeg`, `webp` or `avif`.
    pub format: String,
}

/// `foxglove.FrameTransform`: where a child frame sits in its parent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTransform {
    /// Session clock of the recording side (s).
    pub t_s: f64,
    /// When the transform held.
    pub timestamp: Timestamp,
    /// The parent frame (`odom`).
    pub parent_frame_id: String,
    /// The child frame (`base_link`).
    pub child_frame_id: String,
    /// The child's origin in the parent (m).
    pub translation: Vector3,
    /// The child's orientation in the parent.
    pub rotation: Quaternion,
}

/// The schema of [`PoseInFrame`].
pub fn pose_in_frame() -> Schema {
    Schema::new(
        "foxglove.PoseInFrame",
        &object(
            "foxglove.PoseInFrame",
            "A timestamped pose for an object or reference frame in 3D space",
            &[
                ("t_s", t_s()),
                ("timestamp", time("Timestamp of pose")),
                (
                    "frame_id",
                    string("Frame of reference for pose position and orientation"),
                ),
                ("pose", pose("Pose in 3D space")),
            ],
        ),
    )
}

/// The schema of [`LaserScan`].
pub fn laser_scan() -> Schema {
    Schema::new(
        "foxglove.LaserScan",
        &object(
            "foxglove.LaserScan",
            "A single scan from a planar laser range-finder",
            &[
                ("t_s", t_s()),
                ("timestamp", time("Timestamp of scan")),
                ("frame_id", string("Frame of reference")),
                (
                    "pose",
                    pose("Origin of scan relative to frame of reference; points lie in its x-y plane"),
                ),
                ("start_angle", number("Bearing of first point, in radians")),
                ("end_angle", number("Bearing of last point, in radians")),
                (
                    "ranges",
                    array(
                        json!({"type": "number"}),
                        "Distance of detections from origin, at equally spaced angles from start_angle to end_angle",
                    ),
                ),
                (
                    "intensities",
                    array(json!({"type": "number"}), "Intensity of detections"),
                ),
            ],
        ),
    )
}

/// The schema of [`CompressedImage`].
pub fn compressed_image() -> Schema {
    let mut data = string("Compressed image data");
    if let Some(o) = data.as_object_mut() {
        o.insert("contentEncoding".into(), json!("base64"));
    }
    Schema::new(
        "foxglove.CompressedImage",
        &object(
            "foxglove.CompressedImage",
            "A compressed image",
            &[
                ("t_s", t_s()),
                ("timestamp", time("Timestamp of image")),
                ("frame_id", string("Frame of reference for the image")),
                ("data", data),
                ("format", string("Image format: jpeg, png, webp or avif")),
            ],
        ),
    )
}

/// The schema of [`FrameTransform`].
pub fn frame_transform() -> Schema {
    Schema::new(
        "foxglove.FrameTransform",
        &object(
            "foxglove.FrameTransform",
            "A transform between two reference frames in 3D space",
            &[
                ("t_s", t_s()),
                ("timestamp", time("Timestamp of transform")),
                ("parent_frame_id", string("Name of the parent frame")),
                ("child_frame_id", string("Name of the child frame")),
                ("translation", vector3("Translation component of the transform")),
                ("rotation", quaternion("Rotation component of the transform")),
            ],
        ),
    )
}

/// The `t_s` property every message of a recording has.
pub fn t_s() -> Value {
    number("Session clock of the recording side (s): robot clock for /robot topics, operator clock for /operator")
}

/// Foxglove's `time` object.
pub fn time(description: &str) -> Value {
    let mut t = object(
        "time",
        description,
        &[
            ("sec", json!({"type": "integer", "minimum": 0})),
            ("nsec", json!({"type": "integer", "minimum": 0, "maximum": 999_999_999})),
        ],
    );
    if let Some(o) = t.as_object_mut() {
        o.remove("required");
    }
    t
}

fn vector3(description: &str) -> Value {
    object(
        "foxglove.Vector3",
        description,
        &[
            ("x", number("x coordinate length")),
            ("y", number("y coordinate length")),
            ("z", number("z coordinate length")),
        ],
    )
}

fn quaternion(description: &str) -> Value {
    object(
        "foxglove.Quaternion",
        description,
        &[
            ("x", number("x value")),
            ("y", number("y value")),
            ("z", number("z value")),
            ("w", number("w value")),
        ],
    )
}

fn pose(description: &str) -> Value {
    object(
        "foxglove.Pose",
        description,
        &[
            ("position", vector3("Point denoting position in 3D space")),
            ("orientation", quaternion("Quaternion denoting orientation in 3D space")),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: Serialize>(schema: Schema, sample: &T) {
        schema.assert_conforms(sample);
        assert_eq!(schema.value()["title"], schema.name);
    }

    #[test]
    fn every_struct_matches_its_schema() {
        let timestamp = Timestamp { sec: 1, nsec: 2 };
        let pose = Pose::planar(1.0, 2.0, 0.5);
        check(
            pose_in_frame(),
            &PoseInFrame {
                t_s: 1.0,
                timestamp,
                frame_id: "odom".into(),
                pose,
            },
        );
        check(
            laser_scan(),
            &LaserScan {
                t_s: 1.0,
                timestamp,
                frame_id: "base_link".into(),
                pose,
                start_angle: 0.0,
                end_angle: 6.0,
                ranges: vec![1.0, 2.0],
                intensities: vec![],
            },
        );
        check(
            compressed_image(),
            &CompressedImage {
                t_s: 1.0,
                timestamp,
                frame_id: "camera".into(),
                data: "iVBORw0KGgo=".into(),
                format: "png".into(),
            },
        );
        check(
            frame_transform(),
            &FrameTransform {
                t_s: 1.0,
                timestamp,
                parent_frame_id: "odom".into(),
                child_frame_id: "base_link".into(),
                translation: Vector3::default(),
                rotation: Quaternion::yaw(0.0),
            },
        );
    }

    #[test]
    fn a_heading_is_a_turn_about_z() {
        let q = Quaternion::yaw(std::f64::consts::FRAC_PI_2);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q.z - h).abs() < 1e-12 && (q.w - h).abs() < 1e-12 && q.x == 0.0 && q.y == 0.0);
    }
}
