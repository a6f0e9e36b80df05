//! The pipeline's settings: named presets (`smoke`, `quick`, `paper`) and TOML overrides.
//!
//! A TOML file overrides any setting of the chosen preset: its tables are merged into the
//! preset's (a key given replaces the preset's value; arrays such as `models` are replaced
//! whole), and the result is parsed with unknown fields denied, so a misspelt key is an error
//! that names it instead of a silently ignored setting.

use std::path::Path;

use anyhow::{Context as _, bail};
use serde::{Deserialize, Serialize};

use crate::fsio::read_text;

/// Every setting of a pipeline run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Episode seed of the simulated drives (traffic, weather, noise, routes).
    pub seed: u64,
    /// Recording the training and test drives.
    pub simulate: SimulateSettings,
    /// Pseudo labels (h2) and the k ablation.
    pub labels: LabelSettings,
    /// Training of every model.
    pub train: TrainSettings,
    /// The models to train and evaluate.
    pub models: Vec<ModelSpec>,
    /// Closed-loop evaluation in the test town.
    pub closed_loop: ClosedLoopSettings,
    /// Recorded data (`--dataset nuscenes|a2d2|mcap|synthetic`); unused on the built-in world.
    #[serde(default)]
    pub data: DataSettings,
    /// The paper's Table V (synthetic world only).
    #[serde(default)]
    pub feature_learning: FeatureLearningSettings,
}

/// Table V: features learnt by SSIL on the large pseudo-labelled set, a new head fitted on a
/// small labelled set recorded with another vehicle, against SIL on that small set alone; both
/// driven closed loop with the other vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureLearningSettings {
    /// Whether to run it.
    pub enabled: bool,
    /// Town of the small labelled set: not a training town of the large set (default `town05-v1`,
    /// a procedural variant of town05 with its own layout and palette).
    pub town: String,
    /// Seconds of the small labelled drive.
    pub seconds: f64,
    /// Vehicle preset of the small set and of the closed loop.
    pub vehicle: String,
    /// Backbone of both models (the features come from its CACA SSIL k = 1 model, which must
    /// be among `models`).
    pub backbone: Backbone,
}

impl Default for FeatureLearningSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            town: "town05-v1".into(),
            seconds: 20.0,
            vehicle: "zoe".into(),
            backbone: Backbone::Transfuser,
        }
    }
}

/// Settings for a run on recorded data.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSettings {
    /// Scenes held out for the open-loop test (default: the paper's split for nuScenes and
    /// A2D2, `datasets/*/`; the last scene for a folder of bags).
    pub test_scenes: Option<Vec<String>>,
    /// Use at most this many training scenes (in dataset order).
    pub max_train_scenes: Option<usize>,
    /// Vehicle preset of the labels (default: `zoe` for nuScenes, `q7` for A2D2 and bags).
    pub vehicle: Option<String>,
}

/// What is simulated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulateSettings {
    /// Training towns (built-in names or TOML spec files); the validation split comes from the
    /// end of each of their drives.
    pub train_towns: Vec<String>,
    /// Routes driven per training town.
    pub routes_per_town: u64,
    /// Longest drive per training route, seconds.
    pub seconds_per_route: f64,
    /// The held-out test town (open- and closed-loop evaluation only, never model selection).
    pub test_town: String,
    /// Length of the open-loop test drive, seconds.
    pub test_seconds: f64,
    /// LiDAR beams (16, 32 or 64).
    pub lidar_beams: u32,
    /// LiDAR columns per sweep.
    pub lidar_columns: usize,
    /// Perturb the expert's steering in the training drives with CIL-style pulses, so they
    /// hold recoveries (the pulses' frames are left out of training; the test drive is never
    /// perturbed).
    #[serde(default)]
    pub perturb: bool,
    /// Extra camera views rendered off the recorded pose per augmented frame of the training
    /// drives (PilotNet's shifted and rotated views; `ssil simulate --views`), each labelled
    /// with the steering back to the recorded path: SIL by the expert from the view's pose,
    /// SSIL from the odometry alone (docs/labels.md). 0: none.
    #[serde(default)]
    pub views: usize,
    /// Every this many frames gets the extra views.
    #[serde(default = "two")]
    pub view_every: usize,
    /// Horizontal field of view of the front camera (a 4:1 image), degrees: the recorded
    /// drives, their extra views and every closed-loop drive use it.
    #[serde(default = "default_camera_fov_deg")]
    pub camera_fov_deg: f64,
}

fn two() -> usize {
    2
}

const fn default_camera_fov_deg() -> f64 {
    driving_sim::CameraConfig::DEFAULT_HORIZONTAL_FOV_DEG
}

/// Pseudo labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelSettings {
    /// The temporal intervals whose labels are computed and scored (Table III).
    pub k: Vec<usize>,
    /// Odometry preset: `point-to-plane`, `kiss-icp` or `loam`.
    pub odometry: String,
    /// Look-ahead of the SSIL targets, frames: frame i learns the label of frame i + this
    /// (the motion its command shapes, after the actuator's lag). 0 is the paper's backward
    /// estimator. Offline labelling has the later poses; see `docs/labels.md`.
    #[serde(default)]
    pub lead_frames: usize,
}

/// Training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSettings {
    /// Passes over the training set.
    pub epochs: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// Peak learning rate (AdamW).
    pub lr: f64,
    /// Linear warm-up steps before the cosine decay.
    pub warmup_steps: u64,
    /// The last fraction of every training drive held out for validation (model selection).
    pub validation_fraction: f64,
    /// Loss weight of frames the odometry flagged degenerate (SSIL only; 1 = no down-weighting).
    pub degenerate_weight: f32,
    /// A resumable checkpoint every this many steps (and at every epoch's end).
    pub checkpoint_every_steps: u64,
    /// Photometric augmentation of the training images (brightness, contrast, colour cast;
    /// drawn per sample and epoch from the seed).
    #[serde(default)]
    pub augment: bool,
    /// Weight each training sample's loss by the inverse frequency of its instruction (CIL's
    /// balanced commands), so that the few frames of a junction's turn count as much as the
    /// many of lane following. The validation MSE stays unweighted.
    #[serde(default)]
    pub balance_instructions: bool,
    /// Keep an exponential moving average of the weights with this decay per step, and
    /// validate, select and deploy the average (Polyak averaging); unset: the raw weights.
    #[serde(default)]
    pub ema_decay: Option<f64>,
    /// The seed of the networks' initialisation, sample order and augmentation (default: the
    /// run's `seed`, which also draws the data). Another value retrains the same data from
    /// another start: the spread of the scores over training seeds is the noise floor of a
    /// comparison between two models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// The backbone of a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backbone {
    /// PilotNet, CPU-sized (3 × 64 × 256).
    Pilotnet,
    /// Latent TransFuser, CPU-sized.
    Transfuser,
}

/// The conditioning of a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Conditioning {
    /// CIL module selection.
    Selection,
    /// CIL++ self-attention.
    SelfAttention,
    /// SSIL's CACA (non-degenerate key/value tokens, see the `cross-attention` crate).
    Caca,
    /// CACA as printed (identical key tokens).
    CacaLiteral,
}

/// What a model learns from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Supervision {
    /// The expert's recorded steering (supervised imitation learning).
    Sil,
    /// Pseudo labels from the LiDAR odometry (self-supervised).
    Ssil,
}

/// Which pseudo-label predictor an SSIL model learns from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Predictor {
    /// The Ackermann predictor (h2) with the model's `k`.
    Ackermann,
    /// TransFuser's PID controller on the same poses (Table IV's baseline).
    Pid,
}

/// One model to train and evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Backbone.
    pub backbone: Backbone,
    /// Conditioning.
    pub conditioning: Conditioning,
    /// SIL or SSIL.
    pub supervision: Supervision,
    /// Temporal interval of the pseudo labels (SSIL with the Ackermann predictor).
    #[serde(default = "one")]
    pub k: usize,
    /// Pseudo-label predictor (SSIL).
    #[serde(default = "ackermann")]
    pub predictor: Predictor,
    /// This model's training seed (default: `train.seed`, then the run's `seed`). The same
    /// model listed again with other seeds measures how far one training run's scores spread:
    /// the report then gives each model's mean and range over its seeds. The name gets
    /// `-t<seed>`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// This model's passes over the training set (default `train.epochs`): a backbone that
    /// learns more slowly can train longer than the others of the same run. The name gets
    /// `-e<epochs>`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
}

fn one() -> usize {
    1
}

fn ackermann() -> Predictor {
    Predictor::Ackermann
}

impl ModelSpec {
    /// A model with k = 1 and the Ackermann predictor.
    #[must_use]
    pub const fn new(backbone: Backbone, conditioning: Conditioning, supervision: Supervision) -> Self {
        Self {
            backbone,
            conditioning,
            supervision,
            k: 1,
            predictor: Predictor::Ackermann,
            seed: None,
            epochs: None,
        }
    }

    /// A file-name-safe name, e.g. `transfuser-caca-ssil-k1`.
    #[must_use]
    pub fn name(&self) -> String {
        let b = match self.backbone {
            Backbone::Pilotnet => "pilotnet",
            Backbone::Transfuser => "transfuser",
        };
        let c = match self.conditioning {
            Conditioning::Selection => "selection",
            Conditioning::SelfAttention => "self-attention",
            Conditioning::Caca => "caca",
            Conditioning::CacaLiteral => "caca-literal",
        };
        let name = match (self.supervision, self.predictor) {
            (Supervision::Sil, _) => format!("{b}-{c}-sil"),
            (Supervision::Ssil, Predictor::Ackermann) => format!("{b}-{c}-ssil-k{}", self.k),
            (Supervision::Ssil, Predictor::Pid) => format!("{b}-{c}-ssil-pid"),
        };
        let name = match self.epochs {
            Some(epochs) => format!("{name}-e{epochs}"),
            None => name,
        };
        match self.seed {
            Some(seed) => format!("{name}-t{seed}"),
            None => name,
        }
    }

    /// The name as the paper's tables print it, e.g. `Latent TransFuser (CACA)`.
    #[must_use]
    pub fn network_name(&self) -> String {
        let b = match self.backbone {
            Backbone::Pilotnet => "PilotNet",
            Backbone::Transfuser => "Latent TransFuser",
        };
        let c = match self.conditioning {
            Conditioning::Selection => "selection",
            Conditioning::SelfAttention => "self-attention",
            Conditioning::Caca => "CACA",
            Conditioning::CacaLiteral => "CACA, literal",
        };
        format!("{b} ({c})")
    }

    /// The network configuration.
    #[must_use]
    pub fn net_config(&self) -> driving_net::NetConfig {
        use driving_net::{ConditioningConfig as C, NetConfig};
        let c = match self.conditioning {
            Conditioning::Selection => C::selection(),
            Conditioning::SelfAttention => C::self_attention(),
            Conditioning::Caca => C::caca(),
            Conditioning::CacaLiteral => C::caca_paper_literal(),
        };
        match self.backbone {
            Backbone::Pilotnet => NetConfig::pilotnet_cpu(c),
            Backbone::Transfuser => NetConfig::transfuser_cpu(c),
        }
    }
}

/// Closed-loop evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClosedLoopSettings {
    /// How many evaluation routes of the test town are driven, in each weather.
    pub routes: usize,
    /// Their lengths, m (default: the town's `[evaluation]` lengths). Each drive ends when the
    /// route is completed, failed, or at the CARLA route timeout (0.8 s/m + 5 s).
    #[serde(default)]
    pub route_length_m: Option<[f64; 2]>,
    /// The weathers driven, each with its own episode seed (`seed` + its position here):
    /// default every weather of the test town, the held-out one included.
    #[serde(default)]
    pub weathers: Option<Vec<String>>,
    /// Also drive every model in the first training town, in the weather of its training
    /// drive: separates "cannot drive" from "cannot generalise".
    #[serde(default)]
    pub training_town_diagnostic: bool,
    /// How many routes the diagnostic drives, each once, in the training weathers by turns
    /// (default: `routes` × the number of training weathers, as many drives as the test town
    /// has routes per weather times those weathers).
    #[serde(default)]
    pub diagnostic_routes: Option<usize>,
    /// End a drive whose route completion has not grown for this long, seconds, as `stalled`
    /// (default: never; the CARLA criteria alone, route timeout and 180 s blocked, end it).
    /// The simulator's crash model stops the car where it hit and keeps it there, so a car
    /// pressed against a wall would otherwise use the whole timeout without moving on.
    #[serde(default)]
    pub stall_time_s: Option<f64>,
}

/// The preset names.
pub const PRESETS: [&str; 3] = ["smoke", "quick", "paper"];

impl PipelineConfig {
    /// A preset by name.
    ///
    /// # Errors
    /// For an unknown name.
    pub fn preset(name: &str) -> anyhow::Result<Self> {
        use Backbone::{Pilotnet, Transfuser};
        use Conditioning::{Caca, Selection, SelfAttention};
        use Supervision::{Sil, Ssil};
        let towns = |n: usize| {
            ["town01", "town02", "town03", "town04", "town05"][..n]
                .iter()
                .map(|s| (*s).to_owned())
                .collect::<Vec<_>>()
        };
        let both = |b, c| [ModelSpec::new(b, c, Sil), ModelSpec::new(b, c, Ssil)];
        Ok(match name {
            // Seconds: one town, a few seconds of driving, one short epoch; checks the plumbing.
            "smoke" => Self {
                seed: 1,
                simulate: SimulateSettings {
                    train_towns: towns(1),
                    routes_per_town: 1,
                    seconds_per_route: 8.0,
                    test_town: "town10".into(),
                    test_seconds: 4.0,
                    lidar_beams: 16,
                    lidar_columns: 512,
                    perturb: true,
                    views: 1,
                    view_every: 2,
                    camera_fov_deg: default_camera_fov_deg(),
                },
                labels: LabelSettings {
                    k: vec![1, 2],
                    odometry: "point-to-plane".into(),
                    lead_frames: 2,
                },
                train: TrainSettings {
                    epochs: 2,
                    batch_size: 16,
                    lr: 3e-4,
                    warmup_steps: 2,
                    validation_fraction: 0.2,
                    degenerate_weight: 1.0,
                    checkpoint_every_steps: 2,
                    augment: true,
                    balance_instructions: false,
                    ema_decay: None,
                    seed: None,
                },
                models: both(Pilotnet, Caca).to_vec(),
                closed_loop: ClosedLoopSettings {
                    routes: 1,
                    route_length_m: Some([40.0, 100.0]),
                    weathers: Some(vec!["overcast_dusk".into(), "clear_noon".into()]),
                    training_town_diagnostic: true,
                    diagnostic_routes: None,
                    stall_time_s: Some(10.0),
                },
                data: DataSettings::default(),
                feature_learning: FeatureLearningSettings {
                    enabled: true,
                    seconds: 6.0,
                    backbone: Pilotnet,
                    ..FeatureLearningSettings::default()
                },
            },
            // Both backbones with CACA, SIL and SSIL: about 20 min on 2 cores (see the README).
            "quick" => Self {
                seed: 1,
                simulate: SimulateSettings {
                    train_towns: towns(5),
                    routes_per_town: 2,
                    seconds_per_route: 60.0,
                    test_town: "town10".into(),
                    test_seconds: 60.0,
                    lidar_beams: 32,
                    lidar_columns: 512,
                    perturb: true,
                    views: 1,
                    view_every: 2,
                    camera_fov_deg: default_camera_fov_deg(),
                },
                labels: LabelSettings {
                    k: vec![1, 2, 4, 8],
                    odometry: "point-to-plane".into(),
                    lead_frames: 2,
                },
                train: TrainSettings {
                    epochs: 4,
                    batch_size: 32,
                    lr: 6e-4,
                    warmup_steps: 20,
                    validation_fraction: 0.15,
                    degenerate_weight: 1.0,
                    checkpoint_every_steps: 25,
                    augment: true,
                    balance_instructions: false,
                    ema_decay: None,
                    seed: None,
                },
                models: [both(Pilotnet, Caca), both(Transfuser, Caca)].concat(),
                closed_loop: ClosedLoopSettings {
                    routes: 3,
                    route_length_m: Some([150.0, 300.0]),
                    weathers: None,
                    training_town_diagnostic: true,
                    // 12 different town01 routes: one route left at a junction costs a model up to 1/12 of
                    // its diagnostic score, not 1/6 (the default here would be 3 × 2 = 6).
                    diagnostic_routes: Some(12),
                    stall_time_s: Some(20.0),
                },
                data: DataSettings::default(),
                feature_learning: FeatureLearningSettings::default(),
            },
            // Every comparison of the paper: 2 backbones × 3 conditionings × {SIL, SSIL}, the k
            // ablation and the PID predictor on Latent TransFuser + CACA.
            "paper" => {
                let mut models = Vec::new();
                for c in [Selection, SelfAttention, Caca] {
                    for b in [Pilotnet, Transfuser] {
                        models.extend(both(b, c));
                    }
                }
                for k in [2, 4, 8] {
                    models.push(ModelSpec {
                        k,
                        ..ModelSpec::new(Transfuser, Caca, Ssil)
                    });
                }
                models.push(ModelSpec {
                    predictor: Predictor::Pid,
                    ..ModelSpec::new(Transfuser, Caca, Ssil)
                });
                Self {
                    seed: 1,
                    simulate: SimulateSettings {
                        train_towns: towns(5),
                        routes_per_town: 3,
                        seconds_per_route: 120.0,
                        test_town: "town10".into(),
                        test_seconds: 180.0,
                        lidar_beams: 32,
                        lidar_columns: 1024,
                        perturb: true,
                        views: 1,
                        view_every: 2,
                        camera_fov_deg: default_camera_fov_deg(),
                    },
                    labels: LabelSettings {
                        k: vec![1, 2, 4, 8],
                        odometry: "point-to-plane".into(),
                        lead_frames: 2,
                    },
                    train: TrainSettings {
                        epochs: 20,
                        batch_size: 32,
                        lr: 3e-4,
                        warmup_steps: 200,
                        validation_fraction: 0.15,
                        degenerate_weight: 1.0,
                        checkpoint_every_steps: 200,
                        augment: true,
                        balance_instructions: false,
                        ema_decay: None,
                        seed: None,
                    },
                    models,
                    closed_loop: ClosedLoopSettings {
                        routes: 8,
                        route_length_m: None,
                        weathers: None,
                        training_town_diagnostic: true,
                        diagnostic_routes: None,
                        stall_time_s: None,
                    },
                    data: DataSettings::default(),
                    feature_learning: FeatureLearningSettings {
                        enabled: true,
                        seconds: 60.0,
                        ..FeatureLearningSettings::default()
                    },
                }
            }
            other => bail!("unknown preset `{other}` ({})", PRESETS.join(", ")),
        })
    }

    /// The preset `name` with the TOML file `overrides` merged in (see the module docs).
    ///
    /// # Errors
    /// For an unknown preset, an unreadable file, malformed TOML, an unknown key or a value of
    /// the wrong type (the error names the file), or settings that fail [`Self::validate`].
    pub fn load(name: &str, overrides: Option<&Path>) -> anyhow::Result<Self> {
        let preset = Self::preset(name)?;
        let config = match overrides {
            None => preset,
            Some(path) => {
                let text = read_text(path)?;
                let user: toml::Table =
                    toml::from_str(&text).with_context(|| format!("{}: not valid TOML", path.display()))?;
                let mut merged = toml::Table::try_from(&preset).context("preset as TOML")?;
                merge(&mut merged, user);
                toml::Value::Table(merged)
                    .try_into()
                    .with_context(|| format!("{}: bad setting", path.display()))?
            }
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks the settings a run depends on.
    ///
    /// # Errors
    /// Naming the first bad setting.
    pub fn validate(&self) -> anyhow::Result<()> {
        let s = &self.simulate;
        if s.train_towns.is_empty() {
            bail!("simulate.train_towns: needs at least one town");
        }
        if s.train_towns.contains(&s.test_town) {
            bail!("simulate.test_town {} is also a training town", s.test_town);
        }
        for town in &s.train_towns {
            // A built-in test town, or a variant of one, would leak its layout and palette.
            if let Ok(spec) = driving_sim::TownSpec::builtin_or_variant(town)
                && spec.split != driving_sim::Split::Train
            {
                bail!("simulate.train_towns: {town} is a held-out test town (or a variant of one)");
            }
        }
        let f = &self.feature_learning;
        if f.enabled && s.train_towns.contains(&f.town) {
            bail!(
                "feature_learning.town {} is a training town of the large set: Table V's small set must come from \
                 another town (a variant such as `town01-v1` is one)",
                f.town
            );
        }
        if !(s.seconds_per_route >= 1.0 && s.test_seconds >= 1.0) {
            bail!("simulate.seconds_per_route and simulate.test_seconds must be ≥ 1");
        }
        if s.routes_per_town == 0 {
            bail!("simulate.routes_per_town must be ≥ 1");
        }
        crate::simulate_cmd::front_camera(s.camera_fov_deg, "simulate.camera_fov_deg")?;
        if s.views > 8 || s.view_every == 0 {
            bail!("simulate.views must be in 0..=8 and simulate.view_every ≥ 1");
        }
        if self.labels.k.is_empty() || self.labels.k.contains(&0) {
            bail!("labels.k: needs intervals ≥ 1");
        }
        let t = &self.train;
        if t.epochs == 0 || t.batch_size == 0 {
            bail!("train.epochs and train.batch_size must be ≥ 1");
        }
        if !(t.lr > 0.0 && t.lr.is_finite()) {
            bail!("train.lr must be positive");
        }
        if t.ema_decay.is_some_and(|d| !(d > 0.0 && d < 1.0)) {
            bail!("train.ema_decay must be in (0, 1)");
        }
        if !(0.0..0.9).contains(&t.validation_fraction) || t.validation_fraction.is_nan() {
            bail!("train.validation_fraction must be in [0, 0.9)");
        }
        if !(t.degenerate_weight >= 0.0 && t.degenerate_weight.is_finite()) {
            bail!("train.degenerate_weight must be ≥ 0");
        }
        if t.checkpoint_every_steps == 0 {
            bail!("train.checkpoint_every_steps must be ≥ 1");
        }
        let mut names = std::collections::BTreeSet::new();
        for m in &self.models {
            if m.k == 0 {
                bail!("models: {} has k = 0", m.name());
            }
            if m.epochs == Some(0) {
                bail!("models: {} has epochs = 0", m.name());
            }
            if !names.insert(m.name()) {
                bail!("models: {} is listed twice", m.name());
            }
        }
        let f = &self.feature_learning;
        if f.enabled {
            let features = self.models.iter().any(|m| {
                m.backbone == f.backbone
                    && m.conditioning == Conditioning::Caca
                    && m.supervision == Supervision::Ssil
                    && m.predictor == Predictor::Ackermann
                    && m.k == 1
            });
            if !features {
                bail!("feature_learning: needs a CACA SSIL k = 1 model of its backbone among `models`");
            }
            if f.seconds.is_nan() || f.seconds < 1.0 {
                bail!("feature_learning.seconds must be ≥ 1");
            }
        }
        let c = &self.closed_loop;
        if c.routes == 0 {
            bail!("closed_loop.routes must be ≥ 1");
        }
        if let Some([lo, hi]) = c.route_length_m
            && !(lo > 0.0 && hi >= lo && hi.is_finite())
        {
            bail!("closed_loop.route_length_m must be [min, max] with 0 < min ≤ max");
        }
        if let Some(t) = c.stall_time_s
            && !(t > 0.0 && t.is_finite())
        {
            bail!("closed_loop.stall_time_s must be positive");
        }
        if let Some(w) = &c.weathers {
            if w.is_empty() {
                bail!("closed_loop.weathers: list at least one (or leave it out for all of the test town's)");
            }
            if let Some(bad) = w.iter().find(|n| driving_sim::Weather::by_name(n).is_none()) {
                bail!(
                    "closed_loop.weathers: unknown weather `{bad}` ({})",
                    driving_sim::Weather::NAMES.join(", ")
                );
            }
        }
        Ok(())
    }
}

/// Merges `over` into `base`: tables recursively, any other value replaced.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> tempfile_path::Tmp {
        tempfile_path::Tmp::new(text)
    }

    /// A file under the system temp directory removed on drop (no extra dependency).
    mod tempfile_path {
        pub struct Tmp(pub std::path::PathBuf);
        impl Tmp {
            pub fn new(text: &str) -> Self {
                use std::sync::atomic::{AtomicUsize, Ordering};
                static N: AtomicUsize = AtomicUsize::new(0);
                let p = std::env::temp_dir().join(format!(
                    "ssil-config-{}-{}.toml",
                    std::process::id(),
                    N.fetch_add(1, Ordering::Relaxed)
                ));
                std::fs::write(&p, text).expect("write");
                Self(p)
            }
        }
        impl Drop for Tmp {
            fn drop(&mut self) {
                let _ = std::fs::remove_file(&self.0);
            }
        }
    }

    #[test]
    fn every_preset_is_valid_and_quick_has_both_backbones_under_sil_and_ssil() {
        for p in PRESETS {
            PipelineConfig::preset(p).expect(p).validate().expect(p);
        }
        let q = PipelineConfig::preset("quick").expect("quick");
        let names: Vec<String> = q.models.iter().map(ModelSpec::name).collect();
        for n in [
            "pilotnet-caca-sil",
            "pilotnet-caca-ssil-k1",
            "transfuser-caca-sil",
            "transfuser-caca-ssil-k1",
        ] {
            assert!(names.iter().any(|m| m == n), "{n} missing from {names:?}");
        }
        let paper = PipelineConfig::preset("paper").expect("paper");
        assert_eq!(paper.models.len(), 12 + 3 + 1);
        for p in PRESETS {
            let c = PipelineConfig::preset(p).expect(p);
            assert!(
                !c.simulate.train_towns.contains(&c.feature_learning.town),
                "{p}: Table V's small set comes from a town outside the large set"
            );
        }
    }

    #[test]
    fn the_test_town_its_variants_and_the_small_sets_town_stay_out_of_training() {
        let mut c = PipelineConfig::preset("smoke").expect("smoke");
        c.simulate.train_towns.push("town10-v2".into());
        let e = c.validate().expect_err("a variant of the test town").to_string();
        assert!(e.contains("town10-v2"), "{e}");
        let mut c = PipelineConfig::preset("smoke").expect("smoke");
        c.simulate.train_towns.push("town03-v2".into());
        c.validate()
            .expect("a variant of a training town is a training town");
        c.feature_learning.town = "town03-v2".into();
        let e = c
            .validate()
            .expect_err("small set from a training town")
            .to_string();
        assert!(e.contains("feature_learning.town"), "{e}");
    }

    #[test]
    fn toml_overrides_merge_into_the_preset() {
        let f = write(
            "seed = 7\n[train]\nepochs = 9\n[feature_learning]\nenabled = false\n[[models]]\nbackbone = \"transfuser\"\nconditioning = \"self-attention\"\nsupervision = \"ssil\"\nk = 2\n",
        );
        let c = PipelineConfig::load("smoke", Some(&f.0)).expect("load");
        let smoke = PipelineConfig::preset("smoke").expect("smoke");
        assert_eq!(c.seed, 7);
        assert_eq!(c.train.epochs, 9);
        assert_eq!(
            c.train.batch_size, smoke.train.batch_size,
            "untouched keys keep the preset's"
        );
        assert_eq!(c.models.len(), 1, "arrays are replaced whole");
        assert_eq!(c.models[0].name(), "transfuser-self-attention-ssil-k2");
    }

    #[test]
    fn a_models_own_epochs_name_it_and_zero_is_refused() {
        let f = write(
            "[feature_learning]\nenabled = false\n[[models]]\nbackbone = \"transfuser\"\nconditioning = \"caca\"\nsupervision = \"sil\"\nepochs = 8\nseed = 2\n",
        );
        let c = PipelineConfig::load("smoke", Some(&f.0)).expect("load");
        assert_eq!(c.models[0].epochs, Some(8));
        assert_eq!(c.models[0].name(), "transfuser-caca-sil-e8-t2");
        let smoke = PipelineConfig::preset("smoke").expect("smoke");
        let model = serde_json::to_string(&smoke.models[0]).expect("json");
        assert!(!model.contains("epochs"), "{model}");
        let zero = write(
            "[feature_learning]\nenabled = false\n[[models]]\nbackbone = \"pilotnet\"\nconditioning = \"caca\"\nsupervision = \"sil\"\nepochs = 0\n",
        );
        let e = PipelineConfig::load("smoke", Some(&zero.0)).expect_err("zero epochs");
        assert!(format!("{e:#}").contains("epochs = 0"), "{e:#}");
    }

    #[test]
    fn a_training_seed_names_the_model_and_is_left_out_of_keys_when_unset() {
        let f = write(
            "[train]\nseed = 5\n[feature_learning]\nenabled = false\n[[models]]\nbackbone = \"pilotnet\"\nconditioning = \"caca\"\nsupervision = \"sil\"\n\
             [[models]]\nbackbone = \"pilotnet\"\nconditioning = \"caca\"\nsupervision = \"sil\"\nseed = 2\n",
        );
        let c = PipelineConfig::load("smoke", Some(&f.0)).expect("load");
        assert_eq!(c.train.seed, Some(5));
        assert_eq!(c.models[0].name(), "pilotnet-caca-sil");
        assert_eq!(c.models[1].name(), "pilotnet-caca-sil-t2");
        // Unset, neither seed reaches a stage key: the stages of runs before they existed stay.
        let smoke = PipelineConfig::preset("smoke").expect("smoke");
        let train = serde_json::to_string(&smoke.train).expect("json");
        let model = serde_json::to_string(&smoke.models[0]).expect("json");
        assert!(
            !train.contains("seed") && !model.contains("seed"),
            "{train} {model}"
        );
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors_naming_the_file() {
        let f = write("[train]\nepoch = 3\n");
        let e = format!(
            "{:#}",
            PipelineConfig::load("quick", Some(&f.0)).expect_err("typo")
        );
        assert!(
            e.contains("epoch") && e.contains(&f.0.display().to_string()),
            "{e}"
        );
        let f = write("[train]\nvalidation_fraction = 1.5\n");
        let e = format!(
            "{:#}",
            PipelineConfig::load("quick", Some(&f.0)).expect_err("range")
        );
        assert!(e.contains("validation_fraction"), "{e}");
        let f = write("[simulate]\ncamera_fov_deg = 180.0\n");
        let e = format!(
            "{:#}",
            PipelineConfig::load("quick", Some(&f.0)).expect_err("fov")
        );
        assert!(e.contains("simulate.camera_fov_deg"), "{e}");
        let f = write("[simulate]\ntest_town = \"town01\"\n");
        assert!(
            PipelineConfig::load("quick", Some(&f.0)).is_err(),
            "test town used for training"
        );
        assert!(PipelineConfig::preset("fast").is_err());
        // Table V needs its features model.
        let f =
            write("[[models]]\nbackbone = \"pilotnet\"\nconditioning = \"caca\"\nsupervision = \"sil\"\n");
        let e = format!(
            "{:#}",
            PipelineConfig::load("smoke", Some(&f.0)).expect_err("no features model")
        );
        assert!(e.contains("feature_learning"), "{e}");
    }
}
