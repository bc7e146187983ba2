//! A software rasteriser: perspective camera, depth buffer, perspective-correct normals,
//! a shadow map from one directional light (3 x 3 percentage-closer filtering), hemisphere
//! ambient light and supersampling. Rows are split into bands rasterised in parallel; every
//! pixel sees the triangles in the same order, so the bytes do not depend on the thread
//! count. No GPU, no OpenGL.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::picture::{PartKind, Picture};

/// Where the camera stands, relative to the grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum View {
    /// From the front (-y), a little above the table.
    Front,
    /// From the side (+x), a little above the table.
    Side,
    /// From above.
    Top,
    /// From behind the hand, looking along its approach (the palm's normal).
    Approach,
}

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Eye position (world).
    pub eye: Vector3<f64>,
    /// Point looked at.
    pub target: Vector3<f64>,
    /// Up direction (world).
    pub up: Vector3<f64>,
    /// Vertical field of view (rad).
    pub fov_y: f64,
}

impl Camera {
    /// A camera for `view` that fits the sphere (`centre`, `radius`) into an image of
    /// aspect `width / height`; `approach` is the hand's approach direction (for
    /// [`View::Approach`]).
    pub fn fit(
        view: View,
        centre: Vector3<f64>,
        radius: f64,
        approach: Vector3<f64>,
        aspect: f64,
    ) -> Camera {
        let fov_y = 35f64.to_radians();
        let back = match view {
            View::Front => Vector3::new(0.0, -1.0, 0.55),
            View::Side => Vector3::new(1.0, 0.0, 0.55),
            View::Top => Vector3::new(0.0, -0.08, 1.0),
            View::Approach => -approach + Vector3::new(0.0, 0.0, 0.25),
        }
        .try_normalize(1e-9)
        .unwrap_or(Vector3::new(0.0, -1.0, 0.0));
        let half = (fov_y / 2.0)
            .tan()
            .atan()
            .min(((fov_y / 2.0).tan() * aspect).atan());
        let dist = radius.max(1e-3) / half.sin() * 1.05;
        let up = if back.z.abs() > 0.95 {
            Vector3::y()
        } else {
            Vector3::z()
        };
        Camera {
            eye: centre + back * dist,
            target: centre,
            up,
            fov_y,
        }
    }

    fn basis(&self) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let f = (self.target - self.eye).normalize();
        let r = f.cross(&self.up).normalize();
        let u = r.cross(&f);
        (r, u, f)
    }

    /// Pixel coordinates (x right, y down) and depth of a world point in a `width` x
    /// `height` image; `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>, width: usize, height: usize) -> Option<[f64; 3]> {
        let (r, u, f) = self.basis();
        let d = p - self.eye;
        let z = f.dot(&d);
        if z <= NEAR {
            return None;
        }
        let focal = height as f64 / 2.0 / (self.fov_y / 2.0).tan();
        Some([
            width as f64 / 2.0 + r.dot(&d) / z * focal,
            height as f64 / 2.0 - u.dot(&d) / z * focal,
            z,
        ])
    }
}

const NEAR: f64 = 1e-3;

/// How to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
    /// Cast shadows from the light.
    pub shadows: bool,
    /// Samples per pixel along each axis (2: 4 samples per pixel).
    pub supersample: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: 640,
            height: 480,
            shadows: true,
            supersample: 2,
        }
    }
}

/// An RGB image with, per pixel, the part it shows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
    /// Per pixel, the index of the part seen at its centre sample in the picture's parts
    /// ([`NOTHING`] for the background).
    pub parts: Vec<u32>,
}

/// The part index of background pixels.
pub const NOTHING: u32 = u32::MAX;

impl Image {
    /// A blank image of one colour.
    pub fn filled(width: usize, height: usize, rgb: [u8; 3]) -> Image {
        Image {
            width,
            height,
            rgb: rgb.repeat(width * height),
            parts: vec![NOTHING; width * height],
        }
    }

    /// The colour at (x, y).
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Copies `other` with its top left corner at (x, y), clipped to this image.
    pub fn blit(&mut self, other: &Image, x: usize, y: usize) {
        for row in 0..other.height {
            let ty = y + row;
            if ty >= self.height {
                break;
            }
            let w = other.width.min(self.width.saturating_sub(x));
            let src = 3 * row * other.width;
            let dst = 3 * (ty * self.width + x);
            self.rgb[dst..dst + 3 * w].copy_from_slice(&other.rgb[src..src + 3 * w]);
        }
    }
}

/// What the rasteriser keeps per sample.
#[derive(Clone, Copy)]
struct Sample {
    depth: f32,
    part: u32,
    normal: [f32; 3],
    world: [f32; 3],
}

const EMPTY: Sample = Sample {
    depth: f32::INFINITY,
    part: NOTHING,
    normal: [0.0; 3],
    world: [0.0; 3],
};

/// A triangle projected to the sample grid.
struct Projected {
    /// Screen x, y and 1 / depth per corner.
    s: [[f64; 3]; 3],
    part: u32,
    /// Corner attributes: normal, world position.
    normal: [Vector3<f64>; 3],
    world: [Vector3<f64>; 3],
}

/// The direction towards the light (world).
fn light_dir() -> Vector3<f64> {
    Vector3::new(-0.35, -0.5, 1.0).normalize()
}

/// Renders `picture` seen by `camera`.
pub fn render(picture: &Picture, camera: &Camera, opts: &RenderOptions) -> Image {
    let s = opts.supersample.max(1);
    let (w, h) = (opts.width * s, opts.height * s);
    let (r, u, f) = camera.basis();
    let focal = h as f64 / 2.0 / (camera.fov_y / 2.0).tan();
    let project = |p: &Vector3<f64>| -> Option<[f64; 3]> {
        let d = p - camera.eye;
        let z = f.dot(&d);
        (z > NEAR).then(|| {
            [
                w as f64 / 2.0 + r.dot(&d) / z * focal,
                h as f64 / 2.0 - u.dot(&d) / z * focal,
                1.0 / z,
            ]
        })
    };
    let tris = project_all(picture, &project);
    let samples = rasterise(&tris, w, h);
    let shadow = opts
        .shadows
        .then(|| ShadowMap::new(picture, light_dir(), 1024));
    let view_dir = |world: &Vector3<f64>| (camera.eye - world).normalize();
    let shaded: Vec<[f64; 3]> = samples
        .par_iter()
        .enumerate()
        .map(|(i, smp)| {
            if smp.part == NOTHING {
                let y = (i / w) as f64 / h as f64;
                return background(y);
            }
            let world = v3(&smp.world);
            let mut n = v3(&smp.normal);
            let to_eye = view_dir(&world);
            if n.dot(&to_eye) < 0.0 {
                n = -n;
            }
            let lit = shadow.as_ref().map_or(1.0, |m| m.lit(&world));
            shade(picture, smp.part, &world, &n, &to_eye, lit)
        })
        .collect();
    // Box filter down to the output size; the part of each pixel is its centre sample's.
    let mut rgb = vec![0u8; opts.width * opts.height * 3];
    let mut parts = vec![NOTHING; opts.width * opts.height];
    rgb.par_chunks_mut(opts.width * 3)
        .zip(parts.par_chunks_mut(opts.width))
        .enumerate()
        .for_each(|(y, (row, prow))| {
            for x in 0..opts.width {
                let mut c = [0.0; 3];
                for dy in 0..s {
                    for dx in 0..s {
                        let v = shaded[(y * s + dy) * w + x * s + dx];
                        for a in 0..3 {
                            c[a] += v[a];
                        }
                    }
                }
                for a in 0..3 {
                    row[3 * x + a] = to_srgb(c[a] / (s * s) as f64);
                }
                prow[x] = samples[(y * s + s / 2) * w + x * s + s / 2].part;
            }
        });
    Image {
        width: opts.width,
        height: opts.height,
        rgb,
        parts,
    }
}

fn v3(a: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]))
}

fn to_srgb(linear: f64) -> u8 {
    (linear.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8
}

fn background(y: f64) -> [f64; 3] {
    let top = [0.52, 0.60, 0.72];
    let bottom = [0.86, 0.88, 0.90];
    std::array::from_fn(|a| top[a] + (bottom[a] - top[a]) * y)
}

/// The colour of a lit surface point; `lit` is the fraction of the light that reaches it.
fn shade(
    picture: &Picture,
    part: u32,
    world: &Vector3<f64>,
    n: &Vector3<f64>,
    to_eye: &Vector3<f64>,
    lit: f64,
) -> [f64; 3] {
    let p = &picture.parts[part as usize];
    let mut base = p.color;
    if p.kind == PartKind::Table {
        // A 2 cm checker gives the table scale and depth.
        let cell = 0.02;
        let odd = ((world.x / cell).floor() + (world.y / cell).floor()) as i64 & 1 == 1;
        if odd {
            base = base.map(|c| c * 0.88);
        }
    }
    let l = light_dir();
    let diffuse = n.dot(&l).max(0.0) * lit;
    let half = (l + to_eye).normalize();
    let spec = n.dot(&half).max(0.0).powi(40) * lit * p.shine;
    let ambient = 0.28 + 0.14 * n.z;
    std::array::from_fn(|a| base[a] * (ambient + 0.75 * diffuse) + spec)
}

/// Projects every triangle of the picture.
fn project_all(
    picture: &Picture,
    project: &(dyn Fn(&Vector3<f64>) -> Option<[f64; 3]> + Sync),
) -> Vec<Projected> {
    picture
        .parts
        .par_iter()
        .enumerate()
        .flat_map_iter(|(k, part)| {
            let m = &part.mesh;
            let screen: Vec<Option<[f64; 3]>> =
                m.positions.iter().map(|p| project(&v3(p))).collect();
            m.triangles.iter().filter_map(move |t| {
                let s = [
                    screen[t[0] as usize]?,
                    screen[t[1] as usize]?,
                    screen[t[2] as usize]?,
                ];
                Some(Projected {
                    s,
                    part: k as u32,
                    normal: t.map(|i| v3(&m.normals[i as usize])),
                    world: t.map(|i| v3(&m.positions[i as usize])),
                })
            })
        })
        .collect()
}

/// Rows per band of the parallel rasteriser.
const BAND: usize = 32;

/// The nearest surface sample at every sample position.
fn rasterise(tris: &[Projected], w: usize, h: usize) -> Vec<Sample> {
    let mut out = vec![EMPTY; w * h];
    out.par_chunks_mut(w * BAND)
        .enumerate()
        .for_each(|(band, rows)| {
            let y0 = band * BAND;
            let y1 = y0 + rows.len() / w;
            for t in tris {
                draw(t, rows, w, y0, y1);
            }
        });
    out
}

/// Edge function of (a, b) at p: positive on the left of a -> b in screen space.
#[inline]
fn edge(a: &[f64; 3], b: &[f64; 3], x: f64, y: f64) -> f64 {
    (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
}

fn draw(t: &Projected, rows: &mut [Sample], w: usize, y0: usize, y1: usize) {
    let [a, b, c] = &t.s;
    let area = edge(a, b, c[0], c[1]);
    if area.abs() < 1e-12 {
        return;
    }
    let xmin = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
    let xmax = (a[0].max(b[0]).max(c[0]).ceil() as i64).min(w as i64 - 1);
    let ymin = (a[1].min(b[1]).min(c[1]).floor().max(y0 as f64)) as usize;
    let ymax = (a[1].max(b[1]).max(c[1]).ceil() as i64).min(y1 as i64 - 1);
    if xmax < 0 || ymax < ymin as i64 {
        return;
    }
    for y in ymin..=ymax as usize {
        let py = y as f64 + 0.5;
        for x in xmin..=xmax as usize {
            let px = x as f64 + 0.5;
            let w0 = edge(b, c, px, py) / area;
            let w1 = edge(c, a, px, py) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            // Perspective-correct weights from the corners' 1 / depth.
            let inv = w0 * a[2] + w1 * b[2] + w2 * c[2];
            let depth = (1.0 / inv) as f32;
            let slot = &mut rows[(y - y0) * w + x];
            if depth >= slot.depth {
                continue;
            }
            let (p0, p1, p2) = (w0 * a[2] / inv, w1 * b[2] / inv, w2 * c[2] / inv);
            let n = t.normal[0] * p0 + t.normal[1] * p1 + t.normal[2] * p2;
            let world = t.world[0] * p0 + t.world[1] * p1 + t.world[2] * p2;
            *slot = Sample {
                depth,
                part: t.part,
                normal: [n.x as f32, n.y as f32, n.z as f32],
                world: [world.x as f32, world.y as f32, world.z as f32],
            };
        }
    }
}

/// Depths seen from a directional light over the picture's bounds.
struct ShadowMap {
    size: usize,
    /// Light frame: right, up, forward (towards the scene).
    basis: (Vector3<f64>, Vector3<f64>, Vector3<f64>),
    centre: Vector3<f64>,
    half: f64,
    /// Added to depths so that every one is positive.
    offset: f64,
    depth: Vec<f32>,
    /// Depth texel size, for the bias.
    texel: f64,
}

impl ShadowMap {
    fn new(picture: &Picture, to_light: Vector3<f64>, size: usize) -> ShadowMap {
        let f = -to_light;
        let r = f.cross(&Vector3::z()).normalize();
        let u = r.cross(&f);
        let (centre, radius) = picture.bounding_sphere(true);
        let half = radius * 1.02;
        let to_map = |p: &Vector3<f64>| {
            let d = p - centre;
            [
                (r.dot(&d) / half + 1.0) * 0.5 * size as f64,
                (1.0 - u.dot(&d) / half) * 0.5 * size as f64,
                f.dot(&d) + 2.0 * radius,
            ]
        };
        // Orthographic: rasterise depth directly (the third coordinate interpolates
        // linearly), reusing the triangle setup with 1 / depth replaced by depth.
        let mut depth = vec![f32::INFINITY; size * size];
        for part in &picture.parts {
            if part.kind == PartKind::Table {
                continue; // the table receives shadows; nothing lies below it
            }
            let m = &part.mesh;
            let pts: Vec<[f64; 3]> = m.positions.iter().map(|p| to_map(&v3(p))).collect();
            for t in &m.triangles {
                let (a, b, c) = (
                    &pts[t[0] as usize],
                    &pts[t[1] as usize],
                    &pts[t[2] as usize],
                );
                depth_triangle(a, b, c, &mut depth, size);
            }
        }
        ShadowMap {
            size,
            basis: (r, u, f),
            centre,
            half,
            offset: 2.0 * radius,
            depth,
            texel: 2.0 * half / size as f64,
        }
    }

    /// The fraction of 3 x 3 shadow-map texels around `p` that see `p` lit.
    fn lit(&self, p: &Vector3<f64>) -> f64 {
        let (r, u, f) = self.basis;
        let d = p - self.centre;
        let n = self.size as f64;
        let x = (r.dot(&d) / self.half + 1.0) * 0.5 * n;
        let y = (1.0 - u.dot(&d) / self.half) * 0.5 * n;
        let z = f.dot(&d) + self.offset;
        let bias = 2.5 * self.texel;
        let mut lit = 0;
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let (xi, yi) = (x.floor() as i64 + dx, y.floor() as i64 + dy);
                if xi < 0 || yi < 0 || xi >= self.size as i64 || yi >= self.size as i64 {
                    lit += 1;
                    continue;
                }
                let stored = f64::from(self.depth[yi as usize * self.size + xi as usize]);
                if z <= stored + bias {
                    lit += 1;
                }
            }
        }
        f64::from(lit) / 9.0
    }
}

fn depth_triangle(a: &[f64; 3], b: &[f64; 3], c: &[f64; 3], depth: &mut [f32], size: usize) {
    let area = edge(a, b, c[0], c[1]);
    if area.abs() < 1e-12 {
        return;
    }
    let lo = |v: f64| v.floor().max(0.0) as usize;
    let hi = |v: f64| (v.ceil() as i64).min(size as i64 - 1);
    let (xmin, xmax) = (lo(a[0].min(b[0]).min(c[0])), hi(a[0].max(b[0]).max(c[0])));
    let (ymin, ymax) = (lo(a[1].min(b[1]).min(c[1])), hi(a[1].max(b[1]).max(c[1])));
    if xmax < 0 || ymax < 0 {
        return;
    }
    for y in ymin..=ymax as usize {
        for x in xmin..=xmax as usize {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            let w0 = edge(b, c, px, py) / area;
            let w1 = edge(c, a, px, py) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            let z = (w0 * a[2] + w1 * b[2] + w2 * c[2]) as f32;
            let slot = &mut depth[y * size + x];
            if z < *slot {
                *slot = z;
            }
        }
    }
}
