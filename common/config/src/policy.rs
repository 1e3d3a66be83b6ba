//! The `[policy]`, `[learner]`, `[actor]` and `[eval]` config sections: the picking policy
//! network, the clipped actor-critic learner, the actor loop and the
//! evaluation harness. Paper (*paper*) and reference-code (*code*) values are noted per field.

use crate::InvalidValue;
use crate::eval_set::EvalSet;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Which input streams the policy has: the paper's method, its ablations and its baselines
/// (paper §Baselines).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyVariant {
    /// Frozen CODs stream (RGB-D) and a trainable depth stream (*paper*: "CODs + Depth").
    CodsDepth,
    /// The trainable depth stream only.
    DepthOnly,
    /// The frozen CODs stream only (the merge convs, decoder and value head still train).
    CodsOnly,
    /// Shao et al.: one trainable ResNet34-8s stream on RGB-D into the same U-Net decoder,
    /// trained end to end (no CODs).
    Shao,
    /// The frozen CODs network's output (its D descriptor channels at the input resolution)
    /// straight into a trainable ResNet34-8s + U-Net.
    DirectCods,
    /// VPG (Zeng et al.): a DenseNet-121 fully convolutional trunk on RGB-D, upsampling convs
    /// to the action map, two fully connected layers on the bottleneck for the value.
    Vpg,
}

/// What the trainable stream of a variant reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamInput {
    /// The depth channel (`depth.*`).
    Depth,
    /// RGB-D (`rgbd.*`, Shao).
    Rgbd,
    /// The frozen CODs descriptors (`descriptors.*`, Direct CODs).
    Descriptors,
}

impl StreamInput {
    /// The trainable stream's parameter prefix.
    pub fn prefix(self) -> &'static str {
        match self {
            StreamInput::Depth => "depth",
            StreamInput::Rgbd => "rgbd",
            StreamInput::Descriptors => "descriptors",
        }
    }
}

impl PolicyVariant {
    /// Every variant, in the order of the paper's tables.
    pub const ALL: [PolicyVariant; 6] = [
        PolicyVariant::CodsDepth,
        PolicyVariant::DepthOnly,
        PolicyVariant::CodsOnly,
        PolicyVariant::Shao,
        PolicyVariant::DirectCods,
        PolicyVariant::Vpg,
    ];

    /// The name used in config files.
    pub fn name(self) -> &'static str {
        match self {
            PolicyVariant::CodsDepth => "cods_depth",
            PolicyVariant::DepthOnly => "depth_only",
            PolicyVariant::CodsOnly => "cods_only",
            PolicyVariant::Shao => "shao",
            PolicyVariant::DirectCods => "direct_cods",
            PolicyVariant::Vpg => "vpg",
        }
    }

    /// Whether the variant loads the frozen CODs network (its features or its output).
    pub fn has_cods(self) -> bool {
        !matches!(self, PolicyVariant::DepthOnly | PolicyVariant::Shao | PolicyVariant::Vpg)
    }

    /// Whether the CODs network's five feature levels feed the merge convs.
    pub fn merges_cods_levels(self) -> bool {
        matches!(self, PolicyVariant::CodsDepth | PolicyVariant::CodsOnly)
    }

    /// Whether the variant has the trainable depth stream.
    pub fn has_depth(self) -> bool {
        self.trainable_stream() == Some(StreamInput::Depth)
    }

    /// What the trainable ResNet34-8s stream reads (`None`: no such stream; `vpg` has its
    /// DenseNet instead).
    pub fn trainable_stream(self) -> Option<StreamInput> {
        match self {
            PolicyVariant::CodsDepth | PolicyVariant::DepthOnly => Some(StreamInput::Depth),
            PolicyVariant::CodsOnly | PolicyVariant::Vpg => None,
            PolicyVariant::Shao => Some(StreamInput::Rgbd),
            PolicyVariant::DirectCods => Some(StreamInput::Descriptors),
        }
    }
}

/// The normalization after every conv of the policy's trainable part (depth stream, merges,
/// decoder, value head); the frozen CODs stream keeps its batch norm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyNorm {
    /// Batch norm with its running statistics, which keep their initial 0 and 1: actor and
    /// learner compute the same log-probabilities, but nothing is normalized (the folded convs
    /// of inference are plain convs with a bias).
    Batch,
    /// Group norm (groups of 4 channels), statistics of each sample: the same in actor and
    /// learner, and a normalized network (the reference code uses instance norm in its depth
    /// stream).
    Group,
}

impl PolicyNorm {
    /// The name used in config files.
    pub fn name(self) -> &'static str {
        match self {
            PolicyNorm::Batch => "batch",
            PolicyNorm::Group => "group",
        }
    }
}

/// The arithmetic type of a network's forward passes. Parameters, gradients, Adam's state and
/// outputs (logits, values) stay f32 either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// f32 throughout.
    F32,
    /// Convolutions and activations in bfloat16 (fp32 master weights, batch norm folded into the
    /// convs): the AMX / AVX-512 BF16 units of recent x86 CPUs. Falls back to f32, with a log
    /// line, on a CPU that has neither.
    Bf16,
}

impl Precision {
    /// The name used in config files.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }
}

/// `[policy]`: the two-stream picking network. The CODs stream's shape is `[cods.net]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// `cods_depth`, `depth_only`, `cods_only` (the paper's method and ablations), `shao` or
    /// `direct_cods` or `vpg` (baselines). Default `cods_depth` (*paper*).
    pub variant: PolicyVariant,
    /// CODs weights file (safetensors from `pickfleet cods train`); its SHA-256 is recorded and
    /// every process logs its model card. `"untrained"`: the learner writes a seeded, untrained
    /// CODs stream once to `<checkpoint.dir>/cods-untrained.safetensors` and every process
    /// warns that it uses it. Default `models/cods-rgbd-128/weights.safetensors` (the shipped
    /// model, relative to the working directory: the repository root for `ops/scripts/run.sh`).
    pub cods_weights: PathBuf,
    /// Width multiplier of the trainable stream's ResNet34-8s (depth; RGB-D for `shao`, the
    /// CODs descriptors for `direct_cods`; for `vpg` the DenseNet-121's: growth 32 and 64 initial
    /// features at 1.0) (1.0 = 64/128/256/512,
    /// *paper*). Default 0.125 (CPU-sized).
    pub depth_width: f64,
    /// Width multiplier of the per-level merge convs and the decoder, relative to
    /// 64/64/128/256/512 channels at conv1/layer1–4 (1.0 *paper*). Default 0.125.
    pub decoder_width: f64,
    /// Hidden units of the value head's MLP. Default 64.
    pub value_hidden: i64,
    /// Normalization of the trainable part: `batch` (running statistics, frozen at 0/1) or
    /// `group` (per-sample group norm). Default `batch`.
    pub norm: PolicyNorm,
    /// A learned safety head: two 1×1 convs (`safety.*`) on the decoder's last features, one
    /// logit per action-map cell that the arm cannot pick there safely, trained on the planner's
    /// labels (`learner.safety_head_coef`, needs `sim.grasp.plan_labels`). Acting, the policy
    /// leaves out the cells it predicts unsafe (`safety_threshold`). Not for `vpg` (no decoder).
    /// Default false.
    pub safety_head: bool,
    /// Acting with the safety head, cells whose predicted p_unsafe is at least this are removed
    /// from the valid mask before sampling or the greedy choice (all of them predicted unsafe:
    /// the whole valid mask is used). In (0, 1]; 1 removes only cells predicted surely unsafe.
    /// Default 0.5.
    pub safety_threshold: f64,
    /// A position branch (`position.*`): per action-map cell, a small MLP over the decoder's
    /// last features and the cell's image coordinates (x, y in [−1, 1]) adds to the logit, so
    /// the policy can learn where in the fixed camera's view the arm's approach is risky (the
    /// convolutions alone see position only through what the depth shows). Its output layer
    /// starts at zero: a warm start from a policy without it acts as that policy did. Not for
    /// `vpg`. Default false.
    pub position_branch: bool,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            variant: PolicyVariant::CodsDepth,
            cods_weights: PathBuf::from("models/cods-rgbd-128/weights.safetensors"),
            depth_width: 0.125,
            decoder_width: 0.125,
            value_hidden: 64,
            norm: PolicyNorm::Batch,
            safety_head: false,
            safety_threshold: 0.5,
            position_branch: false,
        }
    }
}

/// `[learner]`: the clipped actor-critic update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Adam learning rate. Default 5e-4 (*paper*; *code*: 1e-4).
    pub lr: f64,
    /// Clipping ε of the probability ratio. Default 0.2 (*paper*).
    pub clip_epsilon: f64,
    /// Weight of the entropy bonus. Default 0.001 (*paper*).
    pub entropy_coef: f64,
    /// Weight of the smooth-L1 value loss. Default 0.5.
    pub value_coef: f64,
    /// Weight of the safety term: −log(1 − p_unsafe), where p_unsafe is the probability the
    /// policy gives to the valid cells the arm's planner labelled unsafe (collision or no IK on
    /// the approach; labels from `sim.grasp.plan_labels`, which it needs). A training signal for
    /// every cell of every step, where the reward only tells about the cell taken. Default 10
    /// (0 = off, the paper's loss).
    pub safety_coef: f64,
    /// Weight of the safety margin term: max(0, `safety_margin` − (ℓ_safe − ℓ_unsafe)), where
    /// ℓ_safe and ℓ_unsafe are the highest log-probabilities of a valid cell the planner labels
    /// safe and of one it labels unsafe: it keeps the most likely cell (the greedy pick) safe by
    /// a margin, and does not fade as p_unsafe falls. Needs `sim.grasp.plan_labels`. Default 0
    /// (off; measured in docs/results/learning.md).
    pub safety_margin_coef: f64,
    /// The margin of that term, in nats (log-probability). Default 4: the most likely unsafe
    /// cell at most e⁻⁴ ≈ 1.8 % as likely as the most likely safe one.
    pub safety_margin: f64,
    /// Weight of the safety head's loss (`policy.safety_head`): binary cross-entropy of its
    /// per-cell logits against the planner's labels (unsafe = height-valid and not labelled
    /// safe) over the height-valid cells of the labelled steps, the two classes weighing half
    /// each (unsafe cells are the fewer in most bins). Needs `sim.grasp.plan_labels`. Default 1.
    pub safety_head_coef: f64,
    /// Discount γ. Default 0.3 (*paper*).
    pub gamma: f64,
    /// GAE λ. Default 1.0 (*code*).
    pub gae_lambda: f64,
    /// Passes over every batch. Default 1 (the reference code's 3 learned no better at equal env
    /// steps and costs 2.15× the learner's work per env step; docs/results/learning.md).
    pub epochs: usize,
    /// Environment steps per update batch. Default 64.
    pub batch_steps: usize,
    /// Steps per minibatch (one optimizer step each). Default 16.
    pub minibatch_steps: usize,
    /// Gradient-norm clip. Default 0.5 (*code*).
    pub max_grad_norm: f64,
    /// Normalize advantages per minibatch to zero mean and unit spread. Default true.
    pub normalize_advantages: bool,
    /// Chunks whose weights lag the learner by more than this many versions are dropped (and
    /// counted). Default 4.
    pub max_policy_lag: u64,
    /// Threads torch may use in the learner (`train`: the whole process). Default 1: on 2 cores
    /// shared with the actors, 2 threads trained half as fast (docs/results/throughput.md).
    pub threads: usize,
    /// `pickfleet train` stops after this many environment steps (0 = until Ctrl-C).
    /// Default 20000.
    pub total_env_steps: u64,
    /// `pickfleet train` also stops after this many seconds (0 = no limit). Default 3600.
    pub max_secs: u64,
    /// New weights go to the actors after every this many updates (and at the start). Default 1.
    pub broadcast_every: u64,
    /// Deterministic lockstep with a single actor, for reproducible runs and exact resume
    /// (slow: the actor waits for every update): every update trains on exactly one chunk, made
    /// by the actor with the newest weights from an episode seeded by (seed, actor, version);
    /// a checkpoint is written after every update. Needs one actor, `broadcast_every` = 1 and
    /// `actor.chunk_steps` >= 2. Default false.
    pub lockstep: bool,
    /// Arithmetic of the update's forward and backward passes (`f32` or `bf16`; the weights,
    /// gradients and Adam's state stay f32). bf16 falls back to f32, with a log line, on a CPU
    /// without AMX or AVX-512 BF16. Default bf16 (measured: docs/results/learning.md).
    pub precision: Precision,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            lr: 5e-4,
            clip_epsilon: 0.2,
            entropy_coef: 0.001,
            value_coef: 0.5,
            safety_coef: 10.0,
            safety_margin_coef: 0.0,
            safety_margin: 4.0,
            safety_head_coef: 1.0,
            gamma: 0.3,
            gae_lambda: 1.0,
            epochs: 1,
            batch_steps: 64,
            minibatch_steps: 16,
            max_grad_norm: 0.5,
            normalize_advantages: true,
            max_policy_lag: 4,
            threads: 1,
            total_env_steps: 20_000,
            max_secs: 3600,
            broadcast_every: 1,
            lockstep: false,
            precision: Precision::Bf16,
        }
    }
}

/// `[actor]`: the actor loop (environment + policy inference → trajectory chunks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// A chunk is sent at the end of every episode or after this many steps. Default 32.
    pub chunk_steps: usize,
    /// Threads torch may use in each actor. Default 1.
    pub threads: usize,
    /// Pick the most likely pixel instead of sampling (training wants false). Default false.
    pub greedy: bool,
    /// Environments each actor process steps in turn, with one batched policy inference for all
    /// of them per step; each has its own episodes, RNG streams and chunks. At most
    /// [`ActorConfig::MAX_ENVS`]; 1 in lockstep. Default 4 (2.1x the env steps/s of one env;
    /// 8 was slower than 4, docs/results/throughput.md).
    pub envs: usize,
    /// Threads that step an actor's environments between two inferences, each free thread taking
    /// the next environment (1: in turn on the actor's thread). Every environment's episodes are
    /// the same on any number (each has its own RNG streams). More than 1 pays on a machine with
    /// cores to spare; on 2 cores the learner needs the other one. Default 1.
    pub env_threads: usize,
    /// Arithmetic of the actor's policy inference (`f32` or `bf16`; falls back to f32, with a log
    /// line, on a CPU without AMX or AVX-512 BF16). Default bf16.
    pub precision: Precision,
}

impl ActorConfig {
    /// Most environments per actor (the environment index has 8 bits of the RNG stream labels).
    pub const MAX_ENVS: usize = 256;
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            chunk_steps: 32,
            threads: 1,
            greedy: false,
            envs: 4,
            env_threads: 1,
            precision: Precision::Bf16,
        }
    }
}

/// `[eval]`: the evaluation harness (`pickfleet eval --policy CKPT`, periodic evaluation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Which bins every evaluation plays ([`EvalSet`]): `validation` (its own seeds and object
    /// instances: what every decision is read on), `test` (the reserved test seeds on the shipped
    /// instances: the table of a candidate that ships) or `legacy` (seeds 0… on the shipped
    /// instances: the tables before the sets existed). `pickfleet eval`, `train`'s periodic
    /// evaluation, the fleet's evaluator and the pipeline's table all follow it. Default
    /// `validation`.
    pub set: EvalSet,
    /// Episodes per (split, object count). Default 50.
    pub episodes: usize,
    /// Offset of the first episode's seed in the set's block of seeds: episode i plays the
    /// set's first seed + seed + i (validation 1 000 000 000…, test 2 000 000 000…, legacy 0…).
    /// Default 0.
    pub seed: u64,
    /// `pickfleet train` evaluates every this many learner updates, the fleet's evaluator every
    /// this many weights versions (0 = never). Default 25.
    pub every_updates: u64,
    /// Episodes of each periodic evaluation, on the bins of `set`: during `train` (test split,
    /// `sim.num_objects`), and per cell of `cells` in the fleet's evaluator. Default 10.
    pub train_episodes: usize,
    /// The cells (`split-objects`, e.g. `test-20`) the fleet's evaluator and the pipeline's
    /// evaluation table run. Default `["test-20"]`.
    pub cells: Vec<String>,
    /// The project's own evaluations of a trained policy — `pickfleet train`'s periodic one, the
    /// fleet's evaluator and the pipeline's table — take the most likely valid cell, as a trained
    /// policy is run (`pickfleet eval --greedy`, `actor.greedy`); false samples the action like a
    /// training actor. `pickfleet eval` itself samples unless given `--greedy`. Default true.
    pub greedy: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            set: EvalSet::Validation,
            episodes: 50,
            seed: 0,
            every_updates: 25,
            train_episodes: 10,
            cells: vec!["test-20".into()],
            greedy: true,
        }
    }
}

/// One cell of `eval.cells`: an object split and an object count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EvalCell {
    /// `train`, `test` or `novel`.
    pub split: String,
    /// Objects per episode.
    pub objects: usize,
}

impl EvalCell {
    /// Parses `split-objects` (`test-20`).
    pub fn parse(text: &str) -> Result<Self, String> {
        let bad = || {
            format!("`{text}` is not `split-objects` (e.g. `test-20`, split train, test or novel)")
        };
        let (split, objects) = text.rsplit_once('-').ok_or_else(bad)?;
        let objects: usize = objects.parse().map_err(|_| bad())?;
        if !matches!(split, "train" | "test" | "novel") || objects == 0 {
            return Err(bad());
        }
        Ok(Self { split: split.to_string(), objects })
    }
}

impl std::fmt::Display for EvalCell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}-{}", self.split, self.objects)
    }
}

fn positive(key: &str, value: f64) -> Result<(), InvalidValue> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(InvalidValue::new(key, format!("must be positive, got {value}")))
    }
}

fn in_unit(key: &str, value: f64) -> Result<(), InvalidValue> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(InvalidValue::new(key, format!("must be in [0, 1], got {value}")))
    }
}

fn at_least_one(key: &str, value: usize) -> Result<(), InvalidValue> {
    if value >= 1 { Ok(()) } else { Err(InvalidValue::new(key, "must be at least 1")) }
}

impl PolicyConfig {
    /// Checks ranges; keys are relative to `[policy]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        for (key, value) in
            [("depth_width", self.depth_width), ("decoder_width", self.decoder_width)]
        {
            positive(key, value)?;
            if value > 4.0 {
                return Err(InvalidValue::new(key, format!("must be at most 4, got {value}")));
            }
        }
        if self.value_hidden < 1 {
            return Err(InvalidValue::new("value_hidden", "must be at least 1"));
        }
        if self.variant.has_cods() && self.cods_weights.as_os_str().is_empty() {
            return Err(InvalidValue::new(
                "cods_weights",
                "is empty: name a CODs weights file (the shipped \
                 models/cods-rgbd-128/weights.safetensors) or \"untrained\"",
            ));
        }
        if !(self.safety_threshold > 0.0 && self.safety_threshold <= 1.0) {
            return Err(InvalidValue::new(
                "safety_threshold",
                format!("must be in (0, 1], got {}", self.safety_threshold),
            ));
        }
        if self.position_branch && self.variant == PolicyVariant::Vpg {
            return Err(InvalidValue::new(
                "position_branch",
                "needs a U-Net decoder: not for variant = \"vpg\"",
            ));
        }
        if self.safety_head && self.variant == PolicyVariant::Vpg {
            return Err(InvalidValue::new(
                "safety_head",
                "needs a U-Net variant: vpg has no decoder features to put it on",
            ));
        }
        Ok(())
    }
}

impl LearnerConfig {
    /// Checks ranges; keys are relative to `[learner]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        positive("lr", self.lr)?;
        positive("clip_epsilon", self.clip_epsilon)?;
        positive("max_grad_norm", self.max_grad_norm)?;
        positive("safety_margin", self.safety_margin)?;
        for (key, value) in [
            ("entropy_coef", self.entropy_coef),
            ("value_coef", self.value_coef),
            ("safety_coef", self.safety_coef),
            ("safety_margin_coef", self.safety_margin_coef),
            ("safety_head_coef", self.safety_head_coef),
        ] {
            if !(value >= 0.0 && value.is_finite()) {
                return Err(InvalidValue::new(key, format!("must be >= 0, got {value}")));
            }
        }
        in_unit("gamma", self.gamma)?;
        in_unit("gae_lambda", self.gae_lambda)?;
        at_least_one("epochs", self.epochs)?;
        at_least_one("batch_steps", self.batch_steps)?;
        at_least_one("minibatch_steps", self.minibatch_steps)?;
        at_least_one("threads", self.threads)?;
        if self.broadcast_every == 0 {
            return Err(InvalidValue::new("broadcast_every", "must be at least 1"));
        }
        if self.lockstep && self.broadcast_every != 1 {
            return Err(InvalidValue::new("broadcast_every", "must be 1 when lockstep = true"));
        }
        if self.minibatch_steps > self.batch_steps {
            return Err(InvalidValue::new(
                "minibatch_steps",
                format!("must be at most batch_steps ({})", self.batch_steps),
            ));
        }
        Ok(())
    }
}

impl ActorConfig {
    /// Checks ranges; keys are relative to `[actor]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        at_least_one("chunk_steps", self.chunk_steps)?;
        at_least_one("threads", self.threads)?;
        at_least_one("envs", self.envs)?;
        at_least_one("env_threads", self.env_threads)?;
        if self.envs > Self::MAX_ENVS {
            return Err(InvalidValue::new(
                "envs",
                format!("must be at most {}, got {}", Self::MAX_ENVS, self.envs),
            ));
        }
        Ok(())
    }
}

impl EvalConfig {
    /// Checks ranges; keys are relative to `[eval]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        at_least_one("episodes", self.episodes)?;
        at_least_one("train_episodes", self.train_episodes)?;
        self.set.first_seed(self.seed, self.episodes.max(self.train_episodes))?;
        if self.cells.is_empty() {
            return Err(InvalidValue::new("cells", "must name at least one cell (e.g. `test-20`)"));
        }
        self.parsed_cells().map(|_| ())
    }

    /// `cells`, parsed (the error names the bad one).
    pub fn parsed_cells(&self) -> Result<Vec<EvalCell>, InvalidValue> {
        self.cells
            .iter()
            .map(|c| EvalCell::parse(c).map_err(|reason| InvalidValue::new("cells", reason)))
            .collect()
    }
}
