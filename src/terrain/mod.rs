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

pub const DEFAULT_PARAMS: &str = include_str!("../../assets/terrains.ron");

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TerrainKind {
    Flat,
    Hill,
    Obstacle,
}

impl TerrainKind {
    pub const ALL: [TerrainKind; 3] = [TerrainKind::Flat, TerrainKind::Hill, TerrainKind::Obstacle];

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
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown terrain {s:?} (expected flat, hill or obstacle)"))
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(rename = "Terrains")]
pub struct TerrainParams {
    pub flat: Flat,
    pub hill: Hill,
    pub obstacle: Obstacle,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flat {}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hill {
    pub length: f32,
    pub width: f32,
    pub x_start: f32,
    pub resolution: f32,
    pub amplitude: f32,
    pub frequency: f32,
    pub octaves: u32,
    pub lacunarity: f32,
    pub gain: f32,
    pub flat_radius: f32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub spacing: f32,
    pub size: f32,
    pub height_min: f32,
    pub height_max: f32,
    pub x_min: f32,
    pub x_max: f32,
    pub half_width: f32,
}

impl TerrainParams {
    pub fn default_params() -> Self {
        Self::parse(Path::new("assets/terrains.ron (embedded)"), DEFAULT_PARAMS.to_string())
            .expect("the embedded terrain parameters are valid")
    }

    pub fn load(file: &Path) -> Result<Self, DataError> {
        let p = ronfile::load(file)?;
        validate(&p)?;
        Ok(p.value)
    }

    pub fn parse(file: &Path, text: String) -> Result<Self, DataError> {
        let p = ronfile::parse(file, text)?;
        validate(&p)?;
        Ok(p.value)
    }
}

fn validate(p: &Parsed<TerrainParams>) -> Result<(), DataError> {
    let h = &p.value.hill;
    let o = &p.value.obstacle;
    let checks: [(&[&str], bool, &str); 10] = [
        (&["hill", "length"], h.length > 0.0, "must be > 0"),
        (&["hill", "width"], h.width > 0.0, "must be > 0"),
        (&["hill", "resolution"], h.resolution > 0.0 && h.resolution <= h.length.min(h.width) / 2.0, "must be > 0 and fit the field"),
        (&["hill", "amplitude"], h.amplitude >= 0.0 && h.amplitude < 5.0, "must lie in [0, 5)"),
        (&["hill", "octaves"], (1..=8).contains(&h.octaves), "must lie in 1..=8"),
        (&["hill", "x_start"], h.x_start < -h.flat_radius && h.x_start + h.length > h.flat_radius, "the field must contain the start area"),
        (&["obstacle", "spacing"], o.spacing > o.size && o.size > 0.0, "spacing must exceed size > 0"),
        (&["obstacle", "height_min"], o.height_min > 0.0 && o.height_min <= o.height_max, "need 0 < height_min <= height_max"),
        (&["obstacle", "x_max"], o.x_max > o.x_min && (o.x_max - o.x_min) / o.spacing < 1000.0, "need x_min < x_max and under 1000 rows"),
        (&["obstacle", "x_min"], o.x_min - 0.5 * o.size > 0.5, "the start cell must stay free (x_min - size/2 > 0.5)"),
    ];
    let finite = [h.length, h.width, h.resolution, h.amplitude, h.frequency, h.lacunarity, h.gain, h.flat_radius]
        .iter()
        .chain([o.spacing, o.size, o.height_min, o.height_max, o.x_min, o.x_max, o.half_width].iter())
        .all(|x| x.is_finite());
    if !finite {
        return Err(p.error_at(&[], "terrain parameters must be finite numbers"));
    }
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
    pub kind: TerrainKind,
    colliders: Vec<Collider>,
    /// Ground height under the start position (the robot's base spawns this much higher).
    pub start_height: f32,
}

impl Terrain {
    /// Builds terrain `kind` from `params`; any randomness comes from `seed`'s
    /// stream `"terrain/<kind>"`.
    pub fn build(kind: TerrainKind, params: &TerrainParams, seed: &SeedKey, friction: f32) -> Terrain {
        let groups = InteractionGroups::new(TERRAIN_GROUP, ROBOT_GROUP, InteractionTestMode::And);
        let finish = |b: ColliderBuilder| b.friction(friction).restitution(0.0).collision_groups(groups).build();
        let mut rng = seed.stream(&format!("terrain/{}", kind.name()));
        let mut colliders = Vec::new();
        match kind {
            TerrainKind::Flat => colliders.push(finish(ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z)))),
            TerrainKind::Hill => {
                let h = &params.hill;
                let noise = Fbm::new(h, &mut rng);
                let nx = (h.length / h.resolution).round() as usize + 1;
                let ny = (h.width / h.resolution).round() as usize + 1;
                // parry's height field is y-up with rows along its local z and
                // columns along its local x; a +90 degree turn about x makes its
                // y our z and its z our -y.
                let mut heights = Array2::zeros(ny, nx);
                for j in 0..nx {
                    let x = h.x_start + h.length * j as f32 / (nx - 1) as f32;
                    for i in 0..ny {
                        let z_local = -0.5 * h.width + h.width * i as f32 / (ny - 1) as f32;
                        heights[(i, j)] = noise.height(x, -z_local);
                    }
                }
                let shape = ColliderBuilder::heightfield(heights, Vector::new(h.length, 1.0, h.width))
                    .translation(Vector::new(h.x_start + 0.5 * h.length, 0.0, 0.0))
                    .rotation(Vector::new(core::f32::consts::FRAC_PI_2, 0.0, 0.0));
                colliders.push(finish(shape));
            }
            TerrainKind::Obstacle => {
                let o = &params.obstacle;
                colliders.push(finish(ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z))));
                let rows = ((o.x_max - o.x_min) / o.spacing).floor() as usize + 1;
                let cols = (2.0 * o.half_width / o.spacing).floor() as usize + 1;
                for r in 0..rows {
                    for c in 0..cols {
                        let height = o.height_min + (o.height_max - o.height_min) * rng.gen::<f32>();
                        let x = o.x_min + r as f32 * o.spacing;
                        let y = -o.half_width + c as f32 * o.spacing;
                        let b = ColliderBuilder::cuboid(0.5 * o.size, 0.5 * o.size, 0.5 * height)
                            .translation(Vector::new(x, y, 0.5 * height));
                        colliders.push(finish(b));
                    }
                }
            }
        }
        Terrain { kind, colliders, start_height: 0.0 }
    }

    /// Inserts the terrain's colliders (shapes shared, not copied).
    pub fn insert(&self, set: &mut ColliderSet) {
        for c in &self.colliders {
            set.insert(c.clone());
        }
    }

    pub fn num_colliders(&self) -> usize {
        self.colliders.len()
    }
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
            let x0 = (h.x_start * f).floor() - 1.0;
            let y0 = (-0.5 * h.width * f).floor() - 1.0;
            let nx = (h.length * f).ceil() as usize + 4;
            let ny = (h.width * f).ceil() as usize + 4;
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

    fn height(&self, x: f32, y: f32) -> f32 {
        let mut s = 0.0;
        for (f, w, lat) in &self.octaves {
            s += w * lat.sample(x * f, y * f);
        }
        // Blend to zero near the start so every episode starts on level ground.
        let r = (x * x + y * y).sqrt();
        let blend = smoothstep((r - self.flat_radius) / self.flat_radius.max(1e-6));
        self.amplitude * s * blend
    }
}

impl Lattice {
    fn sample(&self, u: f32, v: f32) -> f32 {
        let (fu, fv) = ((u - self.x0).floor(), (v - self.y0).floor());
        let (i, j) = (fu as usize, fv as usize);
        let (tu, tv) = (smoothstep(u - self.x0 - fu), smoothstep(v - self.y0 - fv));
        let at = |i: usize, j: usize| self.values[j * self.nx + i];
        let a = at(i, j) + (at(i + 1, j) - at(i, j)) * tu;
        let b = at(i, j + 1) + (at(i + 1, j + 1) - at(i, j + 1)) * tu;
        a + (b - a) * tv
    }
}

fn smoothstep(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}
