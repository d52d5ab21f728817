//! Terrains, each built deterministically from its parameters (in
//! `assets/terrains.ron`) and a seed: flat ground, smooth random hills on a
//! height field, and a regular grid of low box obstacles.
//!
//! A built `Terrain` holds ready colliders; their shapes are reference-counted,
//! so inserting one terrain into many environments' worlds shares the data.

use crate::robot::{ROBOT_GROUP, TERRAIN_GROUP};
use crate::ronfile::{self, DataError, Parsed};
use crate::seed::SeedKey;
use rand::Rng;
use rapier3d::math::Vector;
use rapier3d::parry::utils::Array2;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The embedded default terrain parameters (`assets/terrains.ron`), so the binary
/// runs without the assets folder.
pub(crate) const DEFAULT_PARAMS: &str = include_str!("../../assets/terrains.ron");

/// The three terrains of the study; a run's terrain is named by one of these
/// (`flat`, `hill`, `obstacle` in specs and on the command line).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TerrainKind {
    /// The ground plane z = 0, unbounded.
    Flat,
    /// Smooth random hills: a height field of fractal value noise, level near the start.
    Hill,
    /// A grid of low boxes of random heights on the ground plane.
    Obstacle,
}

impl TerrainKind {
    /// Every terrain, in the order used for tables and loops.
    pub const ALL: [TerrainKind; 3] = [TerrainKind::Flat, TerrainKind::Hill, TerrainKind::Obstacle];

    /// Lower-case name, as in specs, file names and seed streams (`"terrain/<name>"`).
    pub fn name(self) -> &'static str {
        match self {
            TerrainKind::Flat => "flat",
            TerrainKind::Hill => "hill",
            TerrainKind::Obstacle => "obstacle",
        }
    }
}

impl std::fmt::Display for TerrainKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for TerrainKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| format!("unknown terrain {s:?} (expected flat, hill or obstacle)"))
    }
}

/// The parameters of every terrain (`assets/terrains.ron`), validated on load.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(rename = "Terrains")]
pub struct TerrainParams {
    /// How far a robot can get in one episode; bounded terrains must cover it.
    pub reach: Reach,
    /// Flat ground (no parameters).
    pub(crate) flat: Flat,
    /// The hill height field.
    pub(crate) hill: Hill,
    /// The box-obstacle grid.
    pub(crate) obstacle: Obstacle,
}

/// How far a robot can get from the start in one episode: every bounded
/// terrain must cover the square of half-size `radius()` around the start.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reach {
    /// The fastest mean speed over an episode that a policy can reach (m/s).
    pub(crate) max_speed: f32,
    /// The longest episode (s).
    pub(crate) duration: f32,
    /// Extra distance beyond `max_speed * duration` (m).
    pub(crate) margin: f32,
}

impl Reach {
    /// The distance from the start that terrains must cover (m).
    pub fn radius(&self) -> f32 {
        self.max_speed * self.duration + self.margin
    }
}

/// Flat ground: the plane z = 0; it has no parameters.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Flat {}

/// A square height field centred on the start.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Hill {
    /// Half the side of the field (m).
    pub(crate) half_size: f32,
    /// Spacing of the height field's grid points (m, at least 0.01).
    pub(crate) resolution: f32,
    /// Peak height of the noise (m): heights lie in [-amplitude, amplitude].
    pub(crate) amplitude: f32,
    /// Lattice frequency of the first octave (1/m).
    pub(crate) frequency: f32,
    /// Number of noise octaves (1..=8).
    pub(crate) octaves: u32,
    /// Frequency factor from one octave to the next.
    pub(crate) lacunarity: f32,
    /// Weight factor from one octave to the next (weights are then normalised to sum 1).
    pub(crate) gain: f32,
    /// Radius around the start kept level (m); the hills fade in over the next `flat_radius`.
    pub(crate) flat_radius: f32,
}

/// A square grid of boxes centred on the start, on the ground plane.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Obstacle {
    /// Distance between box centres on both axes (m); must exceed `size`.
    pub(crate) spacing: f32,
    /// Side of each box's square footprint (m).
    pub(crate) size: f32,
    /// Lowest box height (m); heights are drawn uniformly in [height_min, height_max].
    pub(crate) height_min: f32,
    /// Highest box height (m), below 1 m.
    pub(crate) height_max: f32,
    /// Half the side of the grid (m).
    pub(crate) half_size: f32,
    /// Boxes coming closer than this to the start on both axes are left out (m).
    pub(crate) start_clear: f32,
}

impl TerrainParams {
    /// The embedded default parameters.
    pub fn default_params() -> Self {
        Self::parse(Path::new("assets/terrains.ron (embedded)"), DEFAULT_PARAMS.to_string())
            .expect("the embedded terrain parameters are valid")
    }

    /// Reads and validates a terrain parameter file.
    pub fn load(file: &Path) -> Result<Self, DataError> {
        let p = ronfile::load(file)?;
        validate(&p)?;
        Ok(p.value)
    }

    /// Parses and validates parameter text (`file` names it in errors).
    pub fn parse(file: &Path, text: String) -> Result<Self, DataError> {
        let p = ronfile::parse(file, text)?;
        validate(&p)?;
        Ok(p.value)
    }
}

fn validate(p: &Parsed<TerrainParams>) -> Result<(), DataError> {
    let (r, h, o) = (&p.value.reach, &p.value.hill, &p.value.obstacle);
    let finite = [r.max_speed, r.duration, r.margin]
        .iter()
        .chain([h.half_size, h.resolution, h.amplitude, h.frequency, h.lacunarity, h.gain, h.flat_radius].iter())
        .chain([o.spacing, o.size, o.height_min, o.height_max, o.half_size, o.start_clear].iter())
        .all(|x| x.is_finite());
    if !finite {
        return Err(p.error_at(&[], "terrain parameters must be finite numbers"));
    }
    let need = r.radius();
    let covers = format!("must cover the reach max_speed * duration + margin = {need} m");
    let checks: [(&[&str], bool, &str); 13] = [
        (&["reach", "max_speed"], r.max_speed > 0.0 && r.max_speed <= 50.0, "must lie in (0, 50]"),
        (&["reach", "duration"], r.duration > 0.0 && r.duration <= 600.0, "must lie in (0, 600]"),
        (&["reach", "margin"], r.margin >= 0.0, "must be >= 0"),
        (&["hill", "half_size"], h.half_size >= need && h.half_size <= 500.0, &covers),
        (
            &["hill", "resolution"],
            h.resolution >= 0.01 && h.half_size / h.resolution <= 2000.0,
            "must be >= 0.01 m and give at most 4001 points a side",
        ),
        (&["hill", "amplitude"], h.amplitude >= 0.0 && h.amplitude < 5.0, "must lie in [0, 5)"),
        (&["hill", "octaves"], (1..=8).contains(&h.octaves), "must lie in 1..=8"),
        (&["hill", "flat_radius"], h.flat_radius >= 0.0 && h.flat_radius < h.half_size, "must lie in [0, half_size)"),
        (&["obstacle", "spacing"], o.spacing > o.size && o.size > 0.0, "spacing must exceed size > 0"),
        (&["obstacle", "height_min"], o.height_min > 0.0 && o.height_min <= o.height_max, "need 0 < height_min <= height_max"),
        (&["obstacle", "half_size"], o.half_size >= need && o.half_size / o.spacing <= 500.0, &covers),
        (&["obstacle", "start_clear"], o.start_clear >= 0.5, "the start cell must stay free (start_clear >= 0.5)"),
        (&["obstacle", "height_max"], o.height_max < 1.0, "must be < 1 m"),
    ];
    for (path, ok, msg) in checks {
        if !ok {
            return Err(p.error_at(path, format!("`{}` {msg}", path.last().unwrap())));
        }
    }
    Ok(())
}

/// A terrain ready to be inserted into worlds.
#[derive(Clone)]
pub struct Terrain {
    /// Which terrain this is.
    pub(crate) kind: TerrainKind,
    colliders: Vec<Collider>,
    /// Ground height under the start position (the robot's base spawns this much higher).
    pub(crate) start_height: f32,
    /// Half the side of the square the terrain covers around the start (None: unbounded).
    pub(crate) half_size: Option<f32>,
    surface: Surface,
}

/// What `Terrain::surface` answers from.
#[derive(Clone)]
enum Surface {
    Plane,
    /// The height field's collider (index into `colliders`), queried by a ray.
    Field(usize),
    /// The box grid: `spacing`, box `size`, cells per side `n` (indices -n..=n), heights row-major (0 = no box).
    Boxes {
        spacing: f32,
        size: f32,
        n: i64,
        heights: Vec<f32>,
    },
}

impl Terrain {
    /// Builds terrain `kind` from `params`; any randomness comes from `seed`'s
    /// stream `"terrain/<kind>"`.
    pub fn build(kind: TerrainKind, params: &TerrainParams, seed: &SeedKey, friction: f32) -> Terrain {
        let groups = InteractionGroups::new(TERRAIN_GROUP, ROBOT_GROUP, InteractionTestMode::And);
        let finish = |b: ColliderBuilder| b.friction(friction).restitution(0.0).collision_groups(groups).build();
        let plane = || finish(ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z)));
        let mut rng = seed.stream(&format!("terrain/{}", kind.name()));
        match kind {
            TerrainKind::Flat => Terrain { kind, colliders: vec![plane()], start_height: 0.0, half_size: None, surface: Surface::Plane },
            TerrainKind::Hill => {
                let h = &params.hill;
                let noise = Fbm::new(h, &mut rng);
                let cells = (2.0 * h.half_size / h.resolution).round() as usize;
                let side = cells as f32 * h.resolution;
                // parry's height field is y-up with rows along its local z and
                // columns along its local x; a +90 degree turn about x makes its
                // y our z and its z our -y.
                let xs: Vec<f32> = (0..=cells).map(|j| -0.5 * side + side * j as f32 / cells as f32).collect();
                let ys: Vec<f32> = (0..=cells).map(|i| -(-0.5 * side + side * i as f32 / cells as f32)).collect();
                let mut heights = Array2::zeros(cells + 1, cells + 1);
                noise.grid(&xs, &ys, |i, j, z| heights[(i, j)] = z);
                let shape = ColliderBuilder::heightfield(heights, Vector::new(side, 1.0, side)).rotation(Vector::new(
                    core::f32::consts::FRAC_PI_2,
                    0.0,
                    0.0,
                ));
                Terrain { kind, colliders: vec![finish(shape)], start_height: 0.0, half_size: Some(0.5 * side), surface: Surface::Field(0) }
            }
            TerrainKind::Obstacle => {
                let o = &params.obstacle;
                let n = (o.half_size / o.spacing).floor() as i64;
                let mut boxes = Vec::new();
                let mut heights = Vec::new();
                for r in -n..=n {
                    for c in -n..=n {
                        let (x, y) = (r as f32 * o.spacing, c as f32 * o.spacing);
                        // Every cell draws its height, so a cell's height does not depend on which cells are cleared.
                        let height = o.height_min + (o.height_max - o.height_min) * rng.gen::<f32>();
                        let clear = x.abs() - 0.5 * o.size < o.start_clear && y.abs() - 0.5 * o.size < o.start_clear;
                        if clear {
                            heights.push(0.0);
                            continue;
                        }
                        heights.push(height);
                        let pose = Pose::from_translation(Vector::new(x, y, 0.5 * height));
                        boxes.push((pose, SharedShape::cuboid(0.5 * o.size, 0.5 * o.size, 0.5 * height)));
                    }
                }
                // One compound collider: a world holds two terrain colliders however many boxes there are.
                let colliders = vec![plane(), finish(ColliderBuilder::compound(boxes))];
                let half_size = Some(n as f32 * o.spacing + 0.5 * o.spacing);
                Terrain {
                    kind,
                    colliders,
                    start_height: 0.0,
                    half_size,
                    surface: Surface::Boxes { spacing: o.spacing, size: o.size, n, heights },
                }
            }
        }
    }

    /// Inserts the terrain's colliders (shapes shared, not copied).
    pub(crate) fn insert(&self, set: &mut ColliderSet) {
        for c in &self.colliders {
            set.insert(c.clone());
        }
    }

    /// Whether world point (x, y) lies on the terrain's extent.
    pub(crate) fn contains(&self, x: f32, y: f32) -> bool {
        self.half_size.is_none_or(|h| x.abs() <= h && y.abs() <= h)
    }

    /// The terrain's surface height at world (x, y), or None off its extent.
    pub fn surface(&self, x: f32, y: f32) -> Option<f32> {
        if !self.contains(x, y) {
            return None;
        }
        match &self.surface {
            Surface::Plane => Some(0.0),
            Surface::Field(i) => {
                let field = self.colliders[*i].shape().as_heightfield().expect("a hill collider is a height field");
                // The field's local frame: x ours, y our z, z our -y (see `build`).
                field_height(field, x, -y)
            }
            Surface::Boxes { spacing, size, n, heights } => {
                let (r, c) = ((x / spacing).round() as i64, (y / spacing).round() as i64);
                let inside = (x - r as f32 * spacing).abs() <= 0.5 * size && (y - c as f32 * spacing).abs() <= 0.5 * size;
                let on_grid = r.abs() <= *n && c.abs() <= *n;
                let top = if inside && on_grid { heights[((r + n) * (2 * n + 1) + c + n) as usize] } else { 0.0 };
                Some(top)
            }
        }
    }
}

/// The height of `field`'s surface above local (x, z): the triangle over the
/// point, interpolated linearly, exactly the surface the contacts see.
fn field_height(field: &HeightField, x: f32, z: f32) -> Option<f32> {
    let (i0, j0) = field.cell_at_point(Vector::new(x, 0.0, z))?;
    // A point on a cell's edge can be quantised into the neighbouring cell: look there too.
    let near = (i0.saturating_sub(1)..=i0 + 1).flat_map(|i| (j0.saturating_sub(1)..=j0 + 1).map(move |j| (i, j)));
    let near = std::iter::once((i0, j0)).chain(near);
    for t in near
        .flat_map(|(i, j)| {
            let (a, b) = field.triangles_at(i, j);
            [a, b]
        })
        .flatten()
    {
        // Barycentric coordinates in the x-z plane.
        let (p, q, r) = (t.a, t.b, t.c);
        let det = (q.x - p.x) * (r.z - p.z) - (r.x - p.x) * (q.z - p.z);
        if det == 0.0 {
            continue;
        }
        let u = ((x - p.x) * (r.z - p.z) - (r.x - p.x) * (z - p.z)) / det;
        let v = ((q.x - p.x) * (z - p.z) - (x - p.x) * (q.z - p.z)) / det;
        let eps = 1e-5;
        if u >= -eps && v >= -eps && u + v <= 1.0 + eps {
            return Some(p.y + u * (q.y - p.y) + v * (r.y - p.y));
        }
    }
    None
}

/// Fractal value noise: octaves of smoothly interpolated random lattice values.
struct Fbm {
    octaves: Vec<(f32, f32, Lattice)>, // (frequency, weight, lattice)
    amplitude: f32,
    flat_radius: f32,
}

struct Lattice {
    x0: f32,
    y0: f32,
    nx: usize,
    values: Vec<f32>,
}

impl Fbm {
    fn new(h: &Hill, rng: &mut impl Rng) -> Self {
        let mut octaves = Vec::new();
        let (mut f, mut w, mut total) = (h.frequency, 1.0f32, 0.0f32);
        for _ in 0..h.octaves {
            // One lattice cell per 1/f metres, covering the field with a margin.
            let x0 = (-h.half_size * f).floor() - 1.0;
            let y0 = x0;
            let nx = (2.0 * h.half_size * f).ceil() as usize + 4;
            let ny = nx;
            let values = (0..nx * ny).map(|_| rng.gen::<f32>() * 2.0 - 1.0).collect();
            octaves.push((f, w, Lattice { x0, y0, nx, values }));
            total += w;
            f *= h.lacunarity;
            w *= h.gain;
        }
        for o in &mut octaves {
            o.1 /= total;
        }
        Fbm { octaves, amplitude: h.amplitude, flat_radius: h.flat_radius }
    }

    /// The height at every (xs[j], ys[i]), passed to `put(i, j, height)`.
    /// A reset draws a new field, so this is on the training's hot path.
    /// Every point takes the f32 operations of evaluating it on its own,
    /// in the same order, so the same bits (`tests::the_grid_is_the_noise_at_each_point`);
    /// what is shared is computed once: each axis' lattice cell and weight
    /// per octave and coordinate, and each grid column's interpolation along
    /// x of every lattice row, which the 12 to 50 points of a lattice cell
    /// along y all read.
    fn grid(&self, xs: &[f32], ys: &[f32], mut put: impl FnMut(usize, usize, f32)) {
        let ays: Vec<Vec<Axis>> = self.octaves.iter().map(|(f, _, lat)| ys.iter().map(|y| axis(y * f, lat.y0)).collect()).collect();
        let mut cols: Vec<Vec<f32>> = self.octaves.iter().map(|(_, _, lat)| vec![0.0; lat.values.len() / lat.nx]).collect();
        // Beyond 3 flat radii the blend is exactly 1.
        let far = 9.0 * self.flat_radius * self.flat_radius;
        for (j, &x) in xs.iter().enumerate() {
            for ((f, _, lat), col) in self.octaves.iter().zip(&mut cols) {
                let ax = axis(x * f, lat.x0);
                for (r, c) in col.iter_mut().enumerate() {
                    *c = lat.along_x(ax, r);
                }
            }
            for (i, &y) in ys.iter().enumerate() {
                let mut s = 0.0;
                for ((_, w, _), (col, ay)) in self.octaves.iter().zip(cols.iter().zip(&ays)) {
                    s += w * along_y(col[ay[i].0], col[ay[i].0 + 1], ay[i].1);
                }
                let r2 = x * x + y * y;
                // Blend to zero near the start so every episode starts on level ground.
                let blend = if r2 > far { 1.0 } else { smoothstep((r2.sqrt() - self.flat_radius) / self.flat_radius.max(1e-6)) };
                put(i, j, self.amplitude * s * blend);
            }
        }
    }
}

/// A coordinate's lattice cell index and smoothed weight along one axis.
type Axis = (usize, f32);

/// The lattice cell index and the smoothed weight of coordinate `u` on an
/// axis whose lattice starts at `u0`.
fn axis(u: f32, u0: f32) -> Axis {
    let fu = (u - u0).floor();
    (fu as usize, smoothstep(u - u0 - fu))
}

impl Lattice {
    /// Lattice row `j` interpolated along x at `(i, tu)` (see `axis`): the
    /// first half of the bilinear interpolation.
    fn along_x(&self, (i, tu): Axis, j: usize) -> f32 {
        let at = |i: usize| self.values[j * self.nx + i];
        at(i) + (at(i + 1) - at(i)) * tu
    }
}

/// The second half: between rows `a` and `b` (interpolated along x) at weight `tv`.
fn along_y(a: f32, b: f32, tv: f32) -> f32 {
    a + (b - a) * tv
}

fn smoothstep(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fractal noise of one point on its own, as the field was first
    /// computed: every octave's cell, weights and bilinear interpolation
    /// from scratch.
    fn at_point(noise: &Fbm, x: f32, y: f32) -> f32 {
        let mut s = 0.0;
        for (f, w, lat) in &noise.octaves {
            let ((i, tu), (j, tv)) = (axis(x * f, lat.x0), axis(y * f, lat.y0));
            let v = |i: usize, j: usize| lat.values[j * lat.nx + i];
            let a = v(i, j) + (v(i + 1, j) - v(i, j)) * tu;
            let b = v(i, j + 1) + (v(i + 1, j + 1) - v(i, j + 1)) * tu;
            s += w * (a + (b - a) * tv);
        }
        let r2 = x * x + y * y;
        let blend = if r2 > 9.0 * noise.flat_radius * noise.flat_radius {
            1.0
        } else {
            smoothstep((r2.sqrt() - noise.flat_radius) / noise.flat_radius.max(1e-6))
        };
        noise.amplitude * s * blend
    }

    /// What the grid shares between points keeps every point's bits: the
    /// stored trainings and evaluations on hill were computed point by point.
    #[test]
    fn the_grid_is_the_noise_at_each_point() {
        let params = TerrainParams::default_params();
        for seed in [0u64, 7, 1 << 40] {
            let key = SeedKey::root(seed);
            let noise = Fbm::new(&params.hill, &mut key.stream("terrain/hill"));
            // A coarse grid over the whole field, origin included, and the far edges.
            let h = params.hill.half_size;
            let xs: Vec<f32> = (0..=260).map(|k| -h + 0.2 * k as f32).chain([h - 1e-3, 0.05, -0.05]).collect();
            let ys: Vec<f32> = (0..=130).map(|k| h - 0.4 * k as f32).chain([0.0, 0.7, -0.9]).collect();
            let mut got = vec![f32::NAN; xs.len() * ys.len()];
            noise.grid(&xs, &ys, |i, j, z| got[i * xs.len() + j] = z);
            for (i, &y) in ys.iter().enumerate() {
                for (j, &x) in xs.iter().enumerate() {
                    let want = at_point(&noise, x, y);
                    assert_eq!(got[i * xs.len() + j].to_bits(), want.to_bits(), "seed {seed}, ({x}, {y})");
                }
            }
        }
    }
}
