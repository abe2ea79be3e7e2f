//! The robot's forward camera as the operator sees it: a small pseudo-3D
//! picture of the simulated world, rendered from a pose at an instant.
//!
//! One ray per column, as [`crate::human::Camera::capture`] casts them
//! ([`Shape::ray_hit`]), then a pinhole projection of every obstacle as a
//! wall of [`ForwardCamera::obstacle_height_m`] standing on the floor: its
//! height on screen falls as 1/depth. Above the horizon is sky; below it a
//! floor tiled in world-fixed squares, so turning and driving show as the
//! tiles sliding past. Everything fades into the horizon's haze with
//! distance, and nothing beyond [`ForwardCamera::range_m`] is drawn, so the
//! narrow, short view of the seed's operators is what the picture shows.
//! Each obstacle keeps one colour (by its index in the world), lit by a
//! headlight (faces turned away are darker), with a dark outline where one
//! obstacle ends and another begins.
//!
//! Pure: the same world, pose and time give the same bytes.

use nalgebra::{Isometry2, Point2, Vector2};

use crate::geometry::Shape;
use crate::world::World;

/// A forward camera fixed to the robot, looking level along its heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForwardCamera {
    /// Pixels across.
    pub width: u16,
    /// Pixels down.
    pub height: u16,
    /// Full horizontal field of view (rad).
    pub fov_rad: f64,
    /// Farthest surface shown (m); beyond it, haze.
    pub range_m: f64,
    /// Height of the lens above the floor (m).
    pub eye_height_m: f64,
    /// Height every obstacle is drawn with (m): the world is 2D, so walls,
    /// pillars and people are all this tall.
    pub obstacle_height_m: f64,
}

impl Default for ForwardCamera {
    /// 160×96 px (a 5:3 picture that PNG-encodes to a few kB), 60° across
    /// and 6 m deep: narrower and shorter than the sonar ring's 10.7 m all
    /// around, as in the seed. The lens is 0.5 m up, obstacles 1.5 m tall.
    fn default() -> Self {
        ForwardCamera {
            width: 160,
            height: 96,
            fov_rad: 60f64.to_radians(),
            range_m: 6.0,
            eye_height_m: 0.5,
            obstacle_height_m: 1.5,
        }
    }
}

/// A [`ForwardCamera`] that cannot render.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("camera `{field}`: {message}")]
pub struct InvalidCamera {
    /// The offending field.
    pub field: &'static str,
    /// What is wrong with it.
    pub message: String,
}

/// Largest field of view (rad): a pinhole's picture grows without bound
/// towards 180°.
pub const MAX_FOV_RAD: f64 = 170.0 * std::f64::consts::PI / 180.0;

/// Largest picture side (px).
pub const MAX_SIDE_PX: u16 = 1024;

impl ForwardCamera {
    /// The default camera with another field of view.
    pub fn with_fov(fov_rad: f64) -> ForwardCamera {
        ForwardCamera {
            fov_rad,
            ..ForwardCamera::default()
        }
    }

    /// Checks that every value is usable.
    pub fn validate(&self) -> Result<(), InvalidCamera> {
        let bad = |field, message: String| Err(InvalidCamera { field, message });
        for (field, side) in [("width", self.width), ("height", self.height)] {
            if side == 0 || side > MAX_SIDE_PX {
                return bad(field, format!("{side} px is outside 1..={MAX_SIDE_PX}"));
            }
        }
        if !(self.fov_rad > 0.0 && self.fov_rad <= MAX_FOV_RAD) {
            return bad("fov_rad", format!("{} rad is outside (0°, 170°]", self.fov_rad));
        }
        for (field, v) in [
            ("range_m", self.range_m),
            ("eye_height_m", self.eye_height_m),
            ("obstacle_height_m", self.obstacle_height_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("{v} must be a positive length"));
            }
        }
        Ok(())
    }

    /// The picture a camera on a robot at `pose` (world frame) takes of
    /// `world` at time `t_s`. An invalid camera (see [`Self::validate`])
    /// still renders something, never panics.
    pub fn render(&self, world: &World, pose: &Isometry2<f64>, t_s: f64) -> Picture {
        let (w, h) = (self.width.max(1), self.height.max(1));
        let origin = Point2::from(pose.translation.vector);
        let range = if self.range_m.is_finite() {
            self.range_m.max(0.0)
        } else {
            0.0
        };
        // Only obstacles that can be within range are placed and cast at.
        let near: Vec<(usize, Shape)> = (0..world.obstacles().len())
            .filter(|&i| {
                let (c, r) = world.bound_at(i, t_s);
                (c - origin).norm() - r <= range
            })
            .map(|i| (i, world.obstacles()[i].shape_at(t_s)))
            .collect();
        let half_tan = (self.fov_rad.clamp(1e-6, MAX_FOV_RAD) / 2.0).tan();
        let focal_px = f64::from(w) / 2.0 / half_tan;
        let columns: Vec<Column> = (0..w)
            .map(|i| {
                // Column 0 is the left edge: bearings count counter-clockwise.
                let x = 1.0 - 2.0 * (f64::from(i) + 0.5) / f64::from(w);
                let bearing = (x * half_tan).atan();
                let dir = pose.rotation * Vector2::new(bearing.cos(), bearing.sin());
                let hit = near
                    .iter()
                    .filter_map(|(k, s)| s.ray_hit(origin, dir, range).map(|t| (t, *k, s)))
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(t, obstacle, shape)| Hit {
                        depth_m: (t * bearing.cos()).max(1e-3),
                        obstacle,
                        facing: facing(shape, origin + dir * t, dir),
                    });
                Column {
                    reach: dir / bearing.cos().max(1e-6),
                    hit,
                }
            })
            .collect();
        let horizon_px = f64::from(h) / 2.0;
        let haze = |depth_m: f64| {
            if range > 0.0 {
                (depth_m / range).clamp(0.0, 1.0).powf(1.5)
            } else {
                1.0
            }
        };
        // What each column and each row needs, worked out once: the
        // per-pixel work is a comparison and, on the floor, a tile lookup.
        let walls: Vec<Option<Wall>> = (0..columns.len())
            .map(|i| {
                let hit = columns[i].hit?;
                let base = PALETTE[hit.obstacle % PALETTE.len()];
                let lit = scale(base, 0.35 + 0.65 * hit.facing);
                let hazy = mix(lit, HAZE, haze(hit.depth_m));
                Some(Wall {
                    top: horizon_px - focal_px * (self.obstacle_height_m - self.eye_height_m) / hit.depth_m,
                    bottom: horizon_px + focal_px * self.eye_height_m / hit.depth_m,
                    colour: rgb(hazy),
                    // Outlines stay dark through the haze: a far obstacle's
                    // shape still reads.
                    rim: rgb(scale(hazy, OUTLINE)),
                    edge: is_edge(&columns, i),
                })
            })
            .collect();
        let rows: Vec<Row> = (0..h)
            .map(|row| {
                let y = f64::from(row) + 0.5;
                if y < horizon_px {
                    let up = (1.0 - y / horizon_px).clamp(0.0, 1.0);
                    Row::Sky(rgb(mix(HAZE, SKY_TOP, up)))
                } else {
                    let depth_m = focal_px * self.eye_height_m / (y - horizon_px).max(1e-6);
                    Row::Floor {
                        depth_m,
                        tiles: FLOOR.map(|c| rgb(mix(c, HAZE, haze(depth_m)))),
                    }
                }
            })
            .collect();
        let mut rgb_out = Vec::with_capacity(usize::from(w) * usize::from(h) * 3);
        for (row, kind) in rows.iter().enumerate() {
            let y = row as f64 + 0.5;
            for (column, wall) in columns.iter().zip(&walls) {
                let pixel = match (wall, kind) {
                    (Some(wall), _) if (wall.top..wall.bottom).contains(&y) => {
                        let rim = wall.edge || y - wall.top < 1.0 || wall.bottom - y < 1.0;
                        if rim { wall.rim } else { wall.colour }
                    }
                    (_, Row::Sky(colour)) => *colour,
                    (_, Row::Floor { depth_m, tiles }) => {
                        // The floor point this pixel sees: along the ray to
                        // the row's depth.
                        let p = origin + column.reach * *depth_m;
                        let tile = ((p.x / TILE_M).floor() + (p.y / TILE_M).floor()).rem_euclid(2.0);
                        tiles[usize::from(tile >= 1.0)]
                    }
                };
                rgb_out.extend_from_slice(&pixel);
            }
        }
        Picture {
            width: w,
            height: h,
            rgb: rgb_out,
        }
    }
}

/// An RGB picture, 8 bits a channel, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Picture {
    width: u16,
    height: u16,
    rgb: Vec<u8>,
}

/// A picture could not be encoded.
#[derive(Debug, thiserror::Error)]
#[error("cannot encode the camera picture as PNG: {0}")]
pub struct PngError(#[from] png::EncodingError);

impl Picture {
    /// Pixels across.
    pub fn width(&self) -> u16 {
        self.width
    }

    /// Pixels down.
    pub fn height(&self) -> u16 {
        self.height
    }

    /// The pixels, three bytes (R, G, B) each, row by row from the top.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// The pixel in column `x`, row `y` (from the top left).
    ///
    /// # Panics
    /// If `x` or `y` is outside the picture.
    pub fn pixel(&self, x: u16, y: u16) -> [u8; 3] {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) outside the picture"
        );
        let i = (usize::from(y) * usize::from(self.width) + usize::from(x)) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// The picture as a PNG file (8-bit RGB). Fast compression: flat sky
    /// and tiled floor compress well, and the encoder runs at the frame
    /// rate.
    pub fn to_png(&self) -> Result<Vec<u8>, PngError> {
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, u32::from(self.width), u32::from(self.height));
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&self.rgb)?;
        writer.finish()?;
        Ok(out)
    }
}

/// Side of the floor's tiles (m).
const TILE_M: f64 = 1.0;
/// Sky at the top of the picture.
const SKY_TOP: [f64; 3] = [70.0, 118.0, 186.0];
/// The haze at the horizon, where far things fade to.
const HAZE: [f64; 3] = [198.0, 210.0, 222.0];
/// The floor's two tiles.
const FLOOR: [[f64; 3]; 2] = [[134.0, 122.0, 106.0], [90.0, 82.0, 72.0]];
/// Obstacle colours, by index in the world: distinct hues of similar
/// brightness, so neighbours differ and none vanishes into the haze.
const PALETTE: [[f64; 3]; 8] = [
    [178.0, 64.0, 52.0],
    [60.0, 140.0, 130.0],
    [200.0, 150.0, 40.0],
    [110.0, 80.0, 170.0],
    [90.0, 150.0, 60.0],
    [50.0, 100.0, 170.0],
    [210.0, 110.0, 40.0],
    [170.0, 70.0, 130.0],
];
/// How dark an outline is, as a fraction of the surface's colour.
const OUTLINE: f64 = 0.45;
/// A neighbouring column this much deeper (ratio) starts another surface.
const DEPTH_STEP: f64 = 1.15;

/// What one column's ray hit.
#[derive(Debug, Clone, Copy)]
struct Hit {
    /// Distance along the heading (not along the ray): what the projection
    /// divides by, so a flat wall ahead stays flat (m).
    depth_m: f64,
    /// Which obstacle.
    obstacle: usize,
    /// How squarely the surface faces the camera, 0 (edge-on) to 1.
    facing: f64,
}

/// One column: its ray and what it hit.
#[derive(Debug, Clone, Copy)]
struct Column {
    /// The ray's direction over the cosine of its bearing: a floor point
    /// at depth d (along the heading) is `origin + reach · d`.
    reach: Vector2<f64>,
    hit: Option<Hit>,
}

/// A column's obstacle as painted: rows from `top` to `bottom` (px).
#[derive(Debug, Clone, Copy)]
struct Wall {
    top: f64,
    bottom: f64,
    colour: [u8; 3],
    rim: [u8; 3],
    /// The column is an outline (see [`is_edge`]).
    edge: bool,
}

/// A row of the picture where no obstacle covers it.
#[derive(Debug, Clone, Copy)]
enum Row {
    /// Above the horizon.
    Sky([u8; 3]),
    /// Below it: the floor at `depth_m` ahead, in its two tile colours.
    Floor { depth_m: f64, tiles: [[u8; 3]; 2] },
}

/// Whether column `i` is where one surface ends: a neighbour sees another
/// obstacle, nothing, or something much nearer or farther.
fn is_edge(columns: &[Column], i: usize) -> bool {
    let Some(hit) = columns[i].hit else { return false };
    let differs = |j: usize| match columns.get(j).and_then(|c| c.hit) {
        Some(other) => {
            other.obstacle != hit.obstacle
                || other.depth_m / hit.depth_m > DEPTH_STEP
                || hit.depth_m / other.depth_m > DEPTH_STEP
        }
        // Beyond the picture's edge is not an outline.
        None => j < columns.len(),
    };
    (i > 0 && differs(i - 1)) || differs(i + 1)
}

/// How squarely `shape`'s surface at `hit` faces a ray along `dir`: the
/// cosine between the surface normal and the way back to the lens.
fn facing(shape: &Shape, hit: Point2<f64>, dir: Vector2<f64>) -> f64 {
    // The normal at the hit: from the surface to a point just in front of it.
    let outside = hit - dir * 1e-3;
    let normal = outside - shape.closest_point(outside);
    let n = normal.norm();
    if n < 1e-9 {
        return 1.0;
    }
    (normal.dot(&-dir) / n).clamp(0.0, 1.0)
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

fn scale(c: [f64; 3], k: f64) -> [f64; 3] {
    c.map(|v| v * k)
}

fn rgb(c: [f64; 3]) -> [u8; 3] {
    // Clamped to 0..=255 first, so the cast cannot wrap.
    c.map(|v| v.round().clamp(0.0, 255.0) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Obstacle;

    fn pillar_at(x: f64) -> World {
        World::new(vec![Obstacle::fixed(Shape::Circle {
            center: Point2::new(x, 0.0),
            radius: 0.3,
        })])
    }

    fn at_origin() -> Isometry2<f64> {
        Isometry2::identity()
    }

    /// Pixels of column `x` that differ from the same column with no
    /// obstacles: what the obstacles cover.
    fn covered(picture: &Picture, empty: &Picture, x: u16) -> usize {
        (0..picture.height())
            .filter(|&y| picture.pixel(x, y) != empty.pixel(x, y))
            .count()
    }

    #[test]
    fn an_obstacle_ahead_fills_the_centre_and_grows_as_it_nears() {
        let camera = ForwardCamera::default();
        let empty = camera.render(&World::default(), &at_origin(), 0.0);
        let far = camera.render(&pillar_at(4.5), &at_origin(), 0.0);
        let near = camera.render(&pillar_at(3.0), &at_origin(), 0.0);
        let centre = camera.width / 2;
        for x in [centre - 2, centre, centre + 1] {
            let (f, n) = (covered(&far, &empty, x), covered(&near, &empty, x));
            assert!(f > 20, "column {x}: the pillar at 4.5 m covers only {f} px");
            assert!(n > f + 10, "column {x}: {n} px at 3 m, {f} px at 4.5 m");
        }
        // At the horizon, the centre shows the pillar, the edges do not.
        let y = camera.height / 2;
        assert_ne!(near.pixel(centre, y), empty.pixel(centre, y));
        assert_eq!(near.pixel(0, y), empty.pixel(0, y));
        assert_eq!(near.pixel(camera.width - 1, y), empty.pixel(camera.width - 1, y));
    }

    #[test]
    fn an_obstacle_to_the_left_is_drawn_on_the_left() {
        let camera = ForwardCamera::default();
        let empty = camera.render(&World::default(), &at_origin(), 0.0);
        // 20° to the left at 3 m, robot at the origin facing +x.
        let bearing = 20f64.to_radians();
        let world = World::new(vec![Obstacle::fixed(Shape::Circle {
            center: Point2::new(3.0 * bearing.cos(), 3.0 * bearing.sin()),
            radius: 0.3,
        })]);
        let picture = camera.render(&world, &at_origin(), 0.0);
        let left: usize = (0..camera.width / 2).map(|x| covered(&picture, &empty, x)).sum();
        let right: usize = (camera.width / 2..camera.width)
            .map(|x| covered(&picture, &empty, x))
            .sum();
        assert!(left > 200 && right == 0, "left {left} px, right {right} px");
    }

    #[test]
    fn nothing_in_range_shows_sky_and_floor_only() {
        let camera = ForwardCamera::default();
        let empty = camera.render(&World::default(), &at_origin(), 0.0);
        // 7 m ahead is past the 6 m range: exactly the empty picture.
        assert_eq!(camera.render(&pillar_at(7.3), &at_origin(), 0.0), empty);
        // Sky above the horizon (blue over red), floor below (red over blue).
        for x in [0, camera.width / 2, camera.width - 1] {
            let [r, _, b] = empty.pixel(x, 0);
            assert!(b > r + 60, "sky at column {x}: {:?}", empty.pixel(x, 0));
            let [r, _, b] = empty.pixel(x, camera.height - 1);
            assert!(r > b, "floor at column {x}: {:?}", empty.pixel(x, camera.height - 1));
        }
    }

    #[test]
    fn the_floor_tiles_are_fixed_to_the_world() {
        let camera = ForwardCamera::default();
        let here = camera.render(&World::default(), &at_origin(), 0.0);
        let moved = camera.render(&World::default(), &Isometry2::new(Vector2::new(0.5, 0.0), 0.0), 0.0);
        let turned = camera.render(&World::default(), &Isometry2::new(Vector2::zeros(), 0.3), 0.0);
        assert_ne!(here, moved, "driving must show on the floor");
        assert_ne!(here, turned, "turning must show on the floor");
        // A whole tile on is the same picture again.
        let tile_on = camera.render(&World::default(), &Isometry2::new(Vector2::new(2.0, 0.0), 0.0), 0.0);
        assert_eq!(here, tile_on);
    }

    #[test]
    fn two_obstacles_side_by_side_get_different_colours_and_an_outline() {
        let camera = ForwardCamera::default();
        let wall = |y0: f64, y1: f64| {
            Obstacle::fixed(Shape::Segment {
                a: Point2::new(3.0, y0),
                b: Point2::new(3.0, y1),
            })
        };
        // Two walls, one on each side of the centre line, at the same depth.
        let world = World::new(vec![wall(0.0, 2.0), wall(-2.0, 0.0)]);
        let picture = camera.render(&world, &at_origin(), 0.0);
        let y = camera.height / 2;
        let (left, right) = (
            picture.pixel(camera.width / 4, y),
            picture.pixel(3 * camera.width / 4, y),
        );
        assert_ne!(left, right);
        let brightness = |p: [u8; 3]| p.iter().map(|&v| u32::from(v)).sum::<u32>();
        let seam = (camera.width / 2 - 1..=camera.width / 2)
            .map(|x| brightness(picture.pixel(x, y)))
            .min()
            .unwrap_or(0);
        assert!(
            seam * 10 < brightness(left).min(brightness(right)) * 7,
            "no outline at the seam"
        );
    }

    #[test]
    fn the_same_inputs_give_the_same_picture_and_moving_obstacles_move() {
        let camera = ForwardCamera::default();
        let world = World::new(vec![Obstacle {
            shape: Shape::Circle {
                center: Point2::new(3.0, -1.5),
                radius: 0.3,
            },
            motion: crate::world::Motion::Constant {
                velocity: Vector2::new(0.0, 1.0),
            },
        }]);
        let a = camera.render(&world, &at_origin(), 1.5);
        assert_eq!(a, camera.render(&world, &at_origin(), 1.5));
        assert_ne!(a, camera.render(&world, &at_origin(), 0.0));
    }

    #[test]
    fn png_decodes_back_to_the_picture() {
        let camera = ForwardCamera::default();
        let picture = camera.render(&pillar_at(2.5), &at_origin(), 0.0);
        let bytes = picture.to_png().unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (160, 96));
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(&buf[..info.buffer_size()], picture.rgb());
    }

    #[test]
    fn a_frame_fits_a_view_message_even_if_nothing_compresses() {
        let camera = ForwardCamera::default();
        let room =
            crate::Scenario::parse(include_str!("../scenarios/cluttered-room.toml"), "cluttered-room.toml").unwrap();
        let picture = camera.render(&room.world(), &room.start_pose(), 0.0);
        let png = picture.to_png().unwrap().len();
        assert!(png < teleop_protocol::MAX_VIEW_BYTES / 4, "{png} bytes");
        // Noise, the worst case for the encoder, still leaves room for the
        // message around it.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let noise = Picture {
            width: camera.width,
            height: camera.height,
            rgb: (0..picture.rgb().len())
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state >> 24) as u8
                })
                .collect(),
        };
        let worst = noise.to_png().unwrap().len();
        assert!(worst + 256 < teleop_protocol::MAX_VIEW_BYTES, "{worst} bytes");
    }

    #[test]
    fn validation_names_the_field_and_bad_cameras_still_render() {
        assert!(ForwardCamera::default().validate().is_ok());
        let bad = [
            (ForwardCamera::with_fov(0.0), "fov_rad"),
            (ForwardCamera::with_fov(f64::NAN), "fov_rad"),
            (ForwardCamera::with_fov(3.0), "fov_rad"),
            (
                ForwardCamera {
                    width: 0,
                    ..ForwardCamera::default()
                },
                "width",
            ),
            (
                ForwardCamera {
                    range_m: f64::INFINITY,
                    ..ForwardCamera::default()
                },
                "range_m",
            ),
        ];
        for (camera, field) in bad {
            assert_eq!(camera.validate().unwrap_err().field, field);
            let picture = camera.render(&pillar_at(2.0), &at_origin(), 0.0);
            assert_eq!(
                picture.rgb().len(),
                usize::from(picture.width()) * usize::from(picture.height()) * 3
            );
        }
    }
}
