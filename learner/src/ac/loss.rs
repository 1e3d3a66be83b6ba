//! The clipped actor-critic loss (PPO-style): the probability ratio against the
//! behaviour (actor's) log-probability, clipped to [1 − ε, 1 + ε]; a smooth-L1 value loss against
//! the GAE returns; an entropy bonus. Also the advantage normalization and the global
//! gradient-norm clip the update applies; the two safety terms over the planner's labels; and
//! the safety head's binary cross-entropy over the same labels.

use tch::{Kind, Reduction, Tensor};

/// Weights of the loss terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Clipping ε.
    pub clip_epsilon: f64,
    /// Weight of the value loss.
    pub value_coef: f64,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
}

/// The loss and its parts (the parts detached, for logging).
#[derive(Debug)]
pub struct LossParts {
    /// What `backward()` is called on: policy + value_coef·value − entropy_coef·entropy.
    pub total: Tensor,
    /// The clipped surrogate, negated (to minimize).
    pub policy: f64,
    /// Smooth-L1 value loss.
    pub value: f64,
    /// Mean entropy of the masked categorical.
    pub entropy: f64,
    /// Share of samples whose ratio was clipped.
    pub clip_fraction: f64,
    /// Mean of (old − new) log-probability: an estimate of KL(behaviour ‖ current).
    pub approx_kl: f64,
    /// The safety term, before its weight (0 when the minibatch has no labels).
    pub safety: f64,
    /// Mean probability of the cells labelled unsafe, over the labelled samples.
    pub unsafe_mass: f64,
    /// Share of labelled samples whose best unsafe cell is within `learner.safety_margin` of
    /// their best safe one.
    pub margin_inside: f64,
    /// The safety head's loss, before its weight (0 without the head or without labels).
    pub safety_head: f64,
}

/// The loss for one minibatch. All inputs are `[N]`: log-probabilities of the taken actions
/// under the current weights (`new_log_probs`, with graph) and the behaviour policy, the
/// advantages (already normalized if wanted), the current values (with graph), the returns, and
/// the per-sample entropy (with graph).
pub fn clipped_loss(
    new_log_probs: &Tensor,
    behaviour_log_probs: &Tensor,
    advantages: &Tensor,
    values: &Tensor,
    returns: &Tensor,
    entropy: &Tensor,
    weights: LossWeights,
) -> LossParts {
    let eps = weights.clip_epsilon;
    let log_ratio = new_log_probs - behaviour_log_probs;
    let ratio = log_ratio.exp();
    let unclipped = &ratio * advantages;
    let clipped = ratio.clamp(1.0 - eps, 1.0 + eps) * advantages;
    let policy = -unclipped.minimum(&clipped).mean(Kind::Float);
    let value = values.smooth_l1_loss(returns, Reduction::Mean, 1.0);
    let entropy = entropy.mean(Kind::Float);
    let total = &policy + &value * weights.value_coef - &entropy * weights.entropy_coef;
    let clip_fraction = tch::no_grad(|| {
        (&ratio - 1.0).abs().gt(eps).to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
    });
    let approx_kl = tch::no_grad(|| (-&log_ratio).mean(Kind::Float).double_value(&[]));
    LossParts {
        policy: policy.double_value(&[]),
        value: value.double_value(&[]),
        entropy: entropy.double_value(&[]),
        total,
        clip_fraction,
        approx_kl,
        safety: 0.0,
        unsafe_mass: 0.0,
        margin_inside: 0.0,
        safety_head: 0.0,
    }
}

/// The safety term of one minibatch: −log(1 − p_unsafe) per sample, where p_unsafe is the
/// probability `log_probs` (`[N, cells]`, masked, with graph) gives to the cells the planner
/// labelled unsafe, each weighed by `unsafe_weight` (`[N, cells]` f32: 1 for a labelled unsafe
/// cell, the sample's weight for one of a sample of cells ([`pickfleet_transport::wire::label_weight`]),
/// 0 for every other cell; all 0 for a sample without labels, which then adds nothing), averaged
/// over the `labelled` samples (`[N]` bool). Returns the term (with graph) and the mean p_unsafe
/// over the labelled samples, detached.
pub fn safety_loss(log_probs: &Tensor, unsafe_weight: &Tensor, labelled: &Tensor) -> (Tensor, f64) {
    let p_unsafe = (log_probs.exp() * unsafe_weight).sum_dim_intlist(-1, false, Kind::Float);
    let labelled = labelled.to_kind(Kind::Float);
    let count = labelled.sum(Kind::Float).clamp_min(1.0);
    let per_sample = -(p_unsafe.neg() + 1.0).clamp_min(1e-6).log();
    let term = (per_sample * &labelled).sum(Kind::Float) / &count;
    let mass =
        tch::no_grad(|| ((&p_unsafe * &labelled).sum(Kind::Float) / &count).double_value(&[]));
    (term, mass)
}

/// The safety margin term of one minibatch: max(0, `margin` − (ℓ_safe − ℓ_unsafe)) per sample,
/// where ℓ_safe is the highest log-probability (`log_probs`, `[N, cells]`, with graph) of a
/// valid cell the planner labels safe (`safe_cells`) and ℓ_unsafe the highest of one it labels
/// unsafe (`unsafe_cells`), averaged over the `labelled` samples; a sample without an unsafe or without
/// a safe valid cell adds 0. It is what a greedy pick needs (its most likely cell safe, by
/// `margin` nats), and unlike −log(1 − p_unsafe) it does not fade as p_unsafe falls: while a
/// sample is inside the margin its two cells get a gradient of 1 each, and none once it is out.
/// Returns the term (with graph) and the share of labelled samples inside the margin, detached.
pub fn safety_margin_loss(
    log_probs: &Tensor,
    safe_cells: &Tensor,
    unsafe_cells: &Tensor,
    labelled: &Tensor,
    margin: f64,
) -> (Tensor, f64) {
    let best = |cells: &Tensor| {
        let (best, _) = log_probs.masked_fill(&cells.logical_not(), -1e30).max_dim(-1, false);
        best
    };
    let both = unsafe_cells
        .any_dim(-1, false)
        .logical_and(&safe_cells.any_dim(-1, false))
        .logical_and(labelled);
    // Rows without both kinds of cell read a meaningless gap: give them `margin` (no gradient).
    let gap = (best(safe_cells) - best(unsafe_cells)).where_self(&both, &Tensor::from(margin));
    let hinge = (-gap + margin).clamp_min(0.0);
    let labelled = labelled.to_kind(Kind::Float);
    let count = labelled.sum(Kind::Float).clamp_min(1.0);
    let term = (&hinge * &labelled).sum(Kind::Float) / &count;
    let inside = tch::no_grad(|| {
        (hinge.gt(0.0).to_kind(Kind::Float).sum(Kind::Float) / &count).double_value(&[])
    });
    (term, inside)
}

/// What [`safety_head_loss`] counts at the acting threshold, over the cells it scores.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HeadCounts {
    /// Unsafe cells predicted unsafe.
    pub true_positives: f64,
    /// Safe cells predicted unsafe.
    pub false_positives: f64,
    /// Unsafe cells predicted safe.
    pub false_negatives: f64,
}

impl HeadCounts {
    /// Share of the cells predicted unsafe that are (0 when none is predicted unsafe).
    pub fn precision(&self) -> f64 {
        ratio(self.true_positives, self.true_positives + self.false_positives)
    }

    /// Share of the unsafe cells predicted unsafe (0 when there are none).
    pub fn recall(&self) -> f64 {
        ratio(self.true_positives, self.true_positives + self.false_negatives)
    }

    /// Both counts summed.
    pub fn add(&mut self, other: HeadCounts) {
        self.true_positives += other.true_positives;
        self.false_positives += other.false_positives;
        self.false_negatives += other.false_negatives;
    }
}

fn ratio(part: f64, whole: f64) -> f64 {
    if whole > 0.0 { part / whole } else { 0.0 }
}

/// The safety head's loss over one minibatch: binary cross-entropy of `unsafe_logits` (`[N,
/// cells]`, with graph) against `unsafe_cells` (`[N, cells]` bool, the planner's "unsafe"),
/// over the `scored` cells only (`[N, cells]` bool: the height-valid cells of labelled steps).
/// The two classes weigh half each (the mean over the unsafe cells and the mean over the safe
/// ones, halved; a class without cells adds 0), so the fewer unsafe cells are not drowned out.
/// Also the counts at `threshold` (p_unsafe ≥ threshold: predicted unsafe), detached.
pub fn safety_head_loss(
    unsafe_logits: &Tensor,
    unsafe_cells: &Tensor,
    scored: &Tensor,
    threshold: f64,
) -> (Tensor, HeadCounts) {
    let target = unsafe_cells.to_kind(Kind::Float);
    let bce = unsafe_logits.binary_cross_entropy_with_logits::<Tensor>(
        &target,
        None,
        None,
        Reduction::None,
    );
    let positive = unsafe_cells.logical_and(scored).to_kind(Kind::Float);
    let negative = unsafe_cells.logical_not().logical_and(scored).to_kind(Kind::Float);
    let class_mean = |weights: &Tensor| {
        (&bce * weights).sum(Kind::Float) / weights.sum(Kind::Float).clamp_min(1.0)
    };
    let term = (class_mean(&positive) + class_mean(&negative)) * 0.5;
    let counts = tch::no_grad(|| {
        let logit_threshold = (threshold / (1.0 - threshold).max(1e-12)).ln();
        let predicted = unsafe_logits.ge(logit_threshold).to_kind(Kind::Float);
        let sum = |t: &Tensor| t.sum(Kind::Float).double_value(&[]);
        HeadCounts {
            true_positives: sum(&(&predicted * &positive)),
            false_positives: sum(&(&predicted * &negative)),
            false_negatives: sum(&((-&predicted + 1.0) * &positive)),
        }
    });
    (term, counts)
}

/// Advantages shifted to mean 0 and scaled to unit standard deviation; fewer than two samples,
/// or no spread, are only centred... unless there is one sample, which is returned as is.
pub fn normalize_advantages(advantages: &Tensor) -> Tensor {
    let n = advantages.size()[0];
    if n < 2 {
        return advantages.shallow_clone();
    }
    let centred = advantages - advantages.mean(Kind::Float);
    let std = advantages.std(true).double_value(&[]);
    if std > 1e-8 { centred / (std + 1e-8) } else { centred }
}

/// Scales every gradient so that their global L2 norm is at most `max_norm`; returns the norm
/// before clipping. Parameters without a gradient are skipped.
pub fn clip_grad_norm(params: &[Tensor], max_norm: f64) -> f64 {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = params.iter().map(Tensor::grad).filter(Tensor::defined).collect();
        let total: f64 = grads.iter().map(|g| g.square().sum(Kind::Double).double_value(&[])).sum();
        let norm = total.sqrt();
        if norm > max_norm {
            let scale = max_norm / (norm + 1e-6);
            for mut g in grads {
                let _ = g.g_mul_scalar_(scale);
            }
        }
        norm
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(values: &[f32]) -> Tensor {
        Tensor::from_slice(values)
    }

    const W: LossWeights = LossWeights { clip_epsilon: 0.2, value_coef: 0.5, entropy_coef: 0.001 };

    #[test]
    fn clipped_surrogate_matches_hand_computation() {
        // Ratios 1.5, 0.5, 1.1, 0.7 (log-prob differences ln r) with advantages +1, +1, −2, −1.
        //   r=1.5, A=+1: min(1.5, 1.2) = 1.2       r=0.5, A=+1: min(0.5, 0.8) = 0.5
        //   r=1.1, A=−2: min(−2.2, −2.2) = −2.2    r=0.7, A=−1: min(−0.7, −0.8) = −0.8
        // policy loss = −(1.2 + 0.5 − 2.2 − 0.8)/4 = 0.325; clipped: 1.5, 0.5, 0.7 → 3/4.
        let old = t(&[-1.0, -2.0, -0.5, -3.0]);
        let new = &old + t(&[1.5f32.ln(), 0.5f32.ln(), 1.1f32.ln(), 0.7f32.ln()]);
        let adv = t(&[1.0, 1.0, -2.0, -1.0]);
        // Values vs returns: errors 0.5 (quadratic: 0.125) and 2 (linear: 1.5), 0, 0 → 0.40625.
        let values = t(&[0.5, 3.0, 0.0, 1.0]);
        let returns = t(&[0.0, 1.0, 0.0, 1.0]);
        let entropy = t(&[2.0, 2.0, 1.0, 1.0]);
        let parts = clipped_loss(&new, &old, &adv, &values, &returns, &entropy, W);
        assert!((parts.policy - 0.325).abs() < 1e-6, "{}", parts.policy);
        assert!((parts.value - 0.40625).abs() < 1e-6, "{}", parts.value);
        assert!((parts.entropy - 1.5).abs() < 1e-6);
        assert!((parts.clip_fraction - 0.75).abs() < 1e-6);
        let total = parts.total.double_value(&[]);
        assert!((total - (0.325 + 0.5 * 0.40625 - 0.001 * 1.5)).abs() < 1e-6, "{total}");
    }

    #[test]
    fn gradient_vanishes_where_the_ratio_is_clipped() {
        // r = 1.5 with A > 0 is clipped (no gradient); r = 1.1 with A > 0 is not: d/dlogp of
        // −r·A/2 = −r·A/2 = −0.55.
        let old = t(&[0.0, 0.0]);
        let new = t(&[1.5f32.ln(), 1.1f32.ln()]).set_requires_grad(true);
        let adv = t(&[1.0, 1.0]);
        let zeros = t(&[0.0, 0.0]);
        let parts = clipped_loss(&new, &old, &adv, &zeros, &zeros, &zeros, W);
        parts.total.backward();
        let grad = Vec::<f32>::try_from(new.grad()).unwrap();
        assert!(grad[0].abs() < 1e-7, "{grad:?}");
        assert!((grad[1] + 0.55).abs() < 1e-6, "{grad:?}");
    }

    #[test]
    fn the_safety_term_only_weighs_labelled_samples_and_pushes_unsafe_cells_down() {
        // Two samples over three cells, uniform: sample 0 has cell 2 unsafe (p = 1/3), sample 1
        // has no labels. Term = −ln(2/3) (the labelled one only), mass 1/3.
        let logits = Tensor::zeros([2, 3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let log_probs = logits.log_softmax(-1, Kind::Float);
        let unsafe_weight = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 0.0, 0.0, 0.0]).reshape([2, 3]);
        let labelled = Tensor::from_slice(&[true, false]);
        let (term, mass) = safety_loss(&log_probs, &unsafe_weight, &labelled);
        assert!((term.double_value(&[]) + (2.0f64 / 3.0).ln()).abs() < 1e-6);
        assert!((mass - 1.0 / 3.0).abs() < 1e-6);
        term.backward();
        let g = Vec::<f32>::try_from(logits.grad().flatten(0, -1)).unwrap();
        // Descending the gradient lowers the unsafe logit and raises the safe ones; the unlabelled
        // sample gets no gradient.
        assert!(g[2] > 0.0 && g[0] < 0.0 && g[1] < 0.0, "{g:?}");
        assert!(g[3..].iter().all(|x| x.abs() < 1e-9), "{g:?}");
    }

    #[test]
    fn the_margin_term_pushes_the_best_unsafe_cell_under_the_best_safe_one_until_the_margin() {
        // Four cells, cell 3 invalid. Sample 0: logits (2, 1, 0) over the valid cells, cell 0
        // unsafe: best safe log-prob is cell 1's, gap ℓ1 − ℓ0 = −1, hinge 1.5 − (−1) = 2.5.
        // Sample 1: cell 2 unsafe, gap 2 > the margin: 0. Sample 2 is labelled but has no unsafe
        // cell: 0. Sample 3 has no labels. Term = 2.5 / 3 labelled; one of three inside.
        let row = [2.0f32, 1.0, 0.0, 0.0];
        let logits = Tensor::from_slice(&[row, row, row, row].concat())
            .reshape([4, 4])
            .set_requires_grad(true);
        let valid = Tensor::from_slice(&[[true, true, true, false]; 4].concat()).reshape([4, 4]);
        let log_probs = pickfleet_nets::policy_io::masked_log_probs(&logits, &valid);
        let unsafe_cells = Tensor::from_slice(
            &[
                [true, false, false, false],
                [false, false, true, false],
                [false; 4],
                [true, false, false, false],
            ]
            .concat(),
        )
        .reshape([4, 4]);
        let labelled = Tensor::from_slice(&[true, true, true, false]);
        let safe_cells = valid.logical_and(&unsafe_cells.logical_not());
        let (term, inside) =
            safety_margin_loss(&log_probs, &safe_cells, &unsafe_cells, &labelled, 1.5);
        assert!((term.double_value(&[]) - 2.5 / 3.0).abs() < 1e-5, "{}", term.double_value(&[]));
        assert!((inside - 1.0 / 3.0).abs() < 1e-6, "{inside}");
        term.backward();
        let g = Vec::<f32>::try_from(logits.grad().flatten(0, -1)).unwrap();
        // Sample 0 only: +1/3 on the unsafe cell's logit, −1/3 on the best safe one's (the
        // log-softmax's shared part cancels in the difference), nothing elsewhere.
        assert!((g[0] - 1.0 / 3.0).abs() < 1e-5 && (g[1] + 1.0 / 3.0).abs() < 1e-5, "{g:?}");
        assert!(g[2..].iter().all(|x| x.abs() < 1e-6), "{g:?}");
    }

    #[test]
    fn the_head_loss_weighs_each_class_half_and_counts_at_the_threshold() {
        // One sample, four cells: cell 3 not scored. Logits 0 (p 1/2) everywhere but cell 1
        // (logit 2). Unsafe: cell 0 only. Unsafe-class mean: ln 2; safe class (cells 1, 2):
        // (softplus(2) + ln 2) / 2. At threshold 0.5 every scored cell is predicted unsafe:
        // tp 1, fp 2, fn 0.
        let logits = Tensor::from_slice(&[0.0f32, 2.0, 0.0, 5.0]).reshape([1, 4]);
        let unsafe_cells = Tensor::from_slice(&[true, false, false, true]).reshape([1, 4]);
        let scored = Tensor::from_slice(&[true, true, true, false]).reshape([1, 4]);
        let (term, counts) = safety_head_loss(&logits, &unsafe_cells, &scored, 0.5);
        let ln2 = 2.0f64.ln();
        let softplus2 = (1.0 + 2.0f64.exp()).ln();
        let want = 0.5 * (ln2 + (softplus2 + ln2) / 2.0);
        assert!((term.double_value(&[]) - want).abs() < 1e-5, "{}", term.double_value(&[]));
        assert_eq!(
            counts,
            HeadCounts { true_positives: 1.0, false_positives: 2.0, false_negatives: 0.0 }
        );
        assert!((counts.precision() - 1.0 / 3.0).abs() < 1e-9 && counts.recall() == 1.0);
        // At 0.9 (logit 2.197) nothing is predicted unsafe.
        let (_, strict) = safety_head_loss(&logits, &unsafe_cells, &scored, 0.9);
        assert_eq!((strict.precision(), strict.recall()), (0.0, 0.0));
    }

    #[test]
    fn advantages_normalize_and_gradients_clip() {
        let a = Vec::<f32>::try_from(normalize_advantages(&t(&[1.0, 2.0, 3.0]))).unwrap();
        assert!(
            (a[0] + 1.0).abs() < 1e-5 && a[1].abs() < 1e-6 && (a[2] - 1.0).abs() < 1e-5,
            "{a:?}"
        );
        assert_eq!(Vec::<f32>::try_from(normalize_advantages(&t(&[4.0]))).unwrap(), vec![4.0]);

        // Gradient (3, 4) has norm 5; clipped to 0.5 it becomes (0.3, 0.4).
        let x = t(&[0.0, 0.0]).set_requires_grad(true);
        (&x * t(&[3.0, 4.0])).sum(Kind::Float).backward();
        let norm = clip_grad_norm(&[x.shallow_clone()], 0.5);
        assert!((norm - 5.0).abs() < 1e-9);
        let g = Vec::<f32>::try_from(x.grad()).unwrap();
        assert!((g[0] - 0.3).abs() < 1e-5 && (g[1] - 0.4).abs() < 1e-5, "{g:?}");
    }
}
