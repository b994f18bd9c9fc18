//! The incremental back end for long dives: a fixed-lag smoother for the live estimate, with the
//! whole graph solved by batch Levenberg-Marquardt on a second thread.
//!
//! Why this shape: the batch solve costs what the whole graph costs (0.85 s at 10,000 poses),
//! but what a new keyframe changes at once is near it. So each step optimises only the
//! variables of the last `window` steps, and the older poses their factors reach (a loop
//! closure's far end) with their neighbours within `reach` keys, under every factor that
//! touches one of them; the variables beyond are held where they are (a prior of
//! [`HELD_SIGMA`]). Every `batch_every` steps the whole graph is handed to a background
//! thread, warm started from the current estimate. `batch_every` steps later its answer is
//! taken, waited for if it is not done: the step that takes it never depends on the thread's
//! speed, so the same input gives the same output, bit for bit. The poses added since are
//! carried along with the last pose the batch solved, and the window is optimised again on top.
//! A loop closure therefore bends the old track where it lands at once, and the rest of the
//! loop one batch later.

use super::pose_graph::{
    BiasPriorFactor, Factor, GraphError, LmParams, NoiseModel, OptimizeReport, PoseGraph, PriorFactor, RobustKernel,
    Values,
};
use crate::geometry::Pose2;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeSet, HashMap};
use std::thread::JoinHandle;

/// How the smoother splits the work.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmootherConfig {
    /// Steps whose variables each step optimises.
    pub window: usize,
    /// Steps between the starts of two batch solves, and from a solve's start to the step that
    /// takes its answer.
    pub batch_every: usize,
    /// Levenberg-Marquardt iterations of the window at most.
    pub window_iterations: usize,
    /// The older poses that the window's factors touch (a loop closure's far end) are
    /// optimised with the window, with their neighbours within this many keys, so that a loop
    /// closure bends the old track where it lands and not only the new one. None: held.
    pub reach: Option<usize>,
    /// Older poses freed a step at most.
    pub reach_budget: usize,
}

impl Default for SmootherConfig {
    fn default() -> Self {
        Self { window: 30, batch_every: 200, window_iterations: 3, reach: Some(3), reach_budget: 1000 }
    }
}

/// The sigma of the prior that holds an older variable in the window's problem: far below any
/// measurement's, so that it does not move, and far above the precision of a double.
pub const HELD_SIGMA: f64 = 1e-6;

/// A batch solve on its way.
struct BatchSolve {
    /// Poses and biases it solves (the keys below these).
    poses: usize,
    biases: usize,
    /// The step it started at and the step whose update takes its answer.
    started: usize,
    due: usize,
    thread: JoinHandle<Result<(Values, OptimizeReport), GraphError>>,
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Variables the window optimised (poses, biases) and older ones it held.
    pub window_poses: usize,
    pub window_biases: usize,
    pub held: usize,
    /// Factors of the window's problem.
    pub factors: usize,
    /// A batch solve's answer was taken at this step: its report.
    pub batch: Option<OptimizeReport>,
}

/// The fixed-lag smoother with its background batch solve.
pub struct FixedLagSmoother {
    config: SmootherConfig,
    factors: Vec<Factor>,
    values: Values,
    /// The factors that touch each pose and each bias.
    pose_factors: Vec<Vec<usize>>,
    bias_factors: Vec<Vec<usize>>,
    /// Poses and biases there were before each step, so that a window of steps is a key range.
    steps: Vec<(usize, usize)>,
    batch: Option<BatchSolve>,
    batch_params: LmParams,
}

impl FixedLagSmoother {
    /// An empty smoother; batch solves use `batch_params`.
    pub fn new(config: SmootherConfig, batch_params: LmParams) -> Self {
        Self {
            config,
            factors: Vec::new(),
            values: Values::default(),
            pose_factors: Vec::new(),
            bias_factors: Vec::new(),
            steps: Vec::new(),
            batch: None,
            batch_params,
        }
    }

    /// The current estimate of every variable.
    pub fn values(&self) -> &Values {
        &self.values
    }

    /// Every factor added so far.
    pub fn factors(&self) -> &[Factor] {
        &self.factors
    }

    /// One step: the new poses and biases (initial guesses, keys continuing the existing ones)
    /// and the new factors, which may touch any variable.
    pub fn update(&mut self, poses: &[Pose2], biases: &[f64], factors: &[Factor]) -> Result<StepReport, GraphError> {
        // Checked before anything is added, so that a refused step leaves the smoother as it was.
        let (n, m) = (self.values.len() + poses.len(), self.values.biases.len() + biases.len());
        for f in factors {
            let (p, b) = f.variables();
            if let Some(&k) = p.iter().flatten().find(|&&k| k >= n) {
                return Err(GraphError::MissingPose(k, n));
            }
            if let Some(&k) = b.iter().flatten().find(|&&k| k >= m) {
                return Err(GraphError::MissingBias(k, m));
            }
        }
        self.steps.push((self.values.len(), self.values.biases.len()));
        self.values.poses.extend_from_slice(poses);
        self.values.biases.extend_from_slice(biases);
        self.pose_factors.resize(n, Vec::new());
        self.bias_factors.resize(m, Vec::new());
        for f in factors {
            let (p, b) = f.variables();
            let id = self.factors.len();
            self.factors.push(*f);
            for k in p.into_iter().flatten() {
                self.pose_factors[k].push(id);
            }
            for k in b.into_iter().flatten() {
                self.bias_factors[k].push(id);
            }
        }
        let step = self.steps.len() - 1;
        let mut report = StepReport::default();
        let mut window = self.config.window.max(1);
        if let Some(batch) = self.batch.take_if(|b| b.due <= step) {
            // The poses added since the batch's snapshot were bent against the old poses as they
            // were: optimised again, all of them, on the batch's answer.
            window += step - batch.started;
            report.batch = Some(self.take_batch(batch)?);
        }
        self.optimise_window(window, &mut report)?;
        if self.batch.is_none() && step.is_multiple_of(self.config.batch_every.max(1)) {
            self.start_batch(step);
        }
        Ok(report)
    }

    /// Waits for the batch solve on its way, if any, takes its answer and optimises the window
    /// on top: what the smoother ends a run with.
    pub fn finish(&mut self) -> Result<Option<OptimizeReport>, GraphError> {
        let Some(batch) = self.batch.take() else { return Ok(None) };
        let window = self.config.window.max(1) + self.steps.len() - 1 - batch.started;
        let report = self.take_batch(batch)?;
        self.optimise_window(window, &mut StepReport::default())?;
        Ok(Some(report))
    }

    fn start_batch(&mut self, step: usize) {
        let mut graph = PoseGraph::new();
        graph.factors = self.factors.clone();
        let values = self.values.clone();
        let params = self.batch_params;
        let thread = std::thread::spawn(move || graph.optimize(&values, &params));
        self.batch = Some(BatchSolve {
            poses: self.values.len(),
            biases: self.values.biases.len(),
            started: step,
            due: step + self.config.batch_every.max(1),
            thread,
        });
    }

    /// The batch's answer for what it solved; the poses added since carried along with the last
    /// pose it solved (their biases kept).
    fn take_batch(&mut self, batch: BatchSolve) -> Result<OptimizeReport, GraphError> {
        let (solved, report) =
            batch.thread.join().map_err(|_| GraphError::Sparse("the batch solve panicked".into()))??;
        if batch.poses > 0 {
            let last = batch.poses - 1;
            let carry = solved.at(last).compose(&self.values.at(last).inverse());
            for k in batch.poses..self.values.len() {
                self.values.poses[k] = carry.compose(&self.values.poses[k]);
            }
        }
        self.values.poses[..batch.poses].copy_from_slice(&solved.poses);
        self.values.biases[..batch.biases].copy_from_slice(&solved.biases);
        Ok(report)
    }

    /// Optimises the variables of the last `window` steps, and the older poses within `reach`
    /// keys of one that the window's factors touch (at most `reach_budget`); the other variables
    /// their factors touch are held.
    fn optimise_window(&mut self, window: usize, report: &mut StepReport) -> Result<(), GraphError> {
        let first_step = self.steps.len().saturating_sub(window);
        let (pose0, bias0) = self.steps[first_step];
        let (n, m) = (self.values.len(), self.values.biases.len());
        let touched = |ids: &mut dyn Iterator<Item = usize>| {
            let mut ids: Vec<usize> = ids.collect();
            ids.sort_unstable();
            ids.dedup();
            ids
        };
        // The free poses: the window's, then the older ones its factors reach, with their
        // neighbours, in key order.
        let window_ids =
            touched(&mut self.pose_factors[pose0..n].iter().chain(&self.bias_factors[bias0..m]).flatten().copied());
        // The far ends of the window's factors, the newest first, until `reach_budget` older
        // poses are free: a graph that closes many loops a step would otherwise free most of it.
        let mut reached = BTreeSet::new();
        if let Some(reach) = self.config.reach {
            let far_ends = window_ids
                .iter()
                .rev()
                .flat_map(|&id| self.factors[id].variables().0.into_iter().flatten())
                .filter(|&k| k < pose0);
            'far: for k in far_ends {
                for j in k.saturating_sub(reach)..(k + reach + 1).min(pose0) {
                    if reached.len() >= self.config.reach_budget {
                        break 'far;
                    }
                    reached.insert(j);
                }
            }
        }
        let free_poses: Vec<usize> = (pose0..n).chain(reached.iter().copied()).collect();
        let ids = if reached.is_empty() {
            window_ids
        } else {
            touched(
                &mut window_ids
                    .iter()
                    .copied()
                    .chain(reached.iter().flat_map(|&k| self.pose_factors[k].iter().copied())),
            )
        };
        // Keys of the problem: the free variables first, then the held ones.
        let mut pose_map: HashMap<usize, usize> = free_poses.iter().enumerate().map(|(i, &k)| (k, i)).collect();
        let mut bias_map: HashMap<usize, usize> = (bias0..m).map(|k| (k, k - bias0)).collect();
        let (mut held_poses, mut held_biases) = (Vec::new(), Vec::new());
        for &id in &ids {
            let (p, b) = self.factors[id].variables();
            for k in p.into_iter().flatten() {
                pose_map.entry(k).or_insert_with(|| {
                    held_poses.push(k);
                    free_poses.len() + held_poses.len() - 1
                });
            }
            for k in b.into_iter().flatten() {
                bias_map.entry(k).or_insert_with(|| {
                    held_biases.push(k);
                    m - bias0 + held_biases.len() - 1
                });
            }
        }
        let mut graph = PoseGraph::new();
        graph.factors = ids.iter().map(|&id| self.factors[id].rekeyed(|k| pose_map[&k], |k| bias_map[&k])).collect();
        let values = Values {
            poses: free_poses.iter().chain(&held_poses).map(|&k| self.values.poses[k]).collect(),
            biases: (bias0..m).chain(held_biases.iter().copied()).map(|k| self.values.biases[k]).collect(),
        };
        let held = NoiseModel::from_sigmas(HELD_SIGMA, HELD_SIGMA, HELD_SIGMA);
        for (i, &k) in held_poses.iter().enumerate() {
            let key = free_poses.len() + i;
            graph.add(Factor::Prior(PriorFactor {
                key,
                prior: self.values.at(k),
                noise: held,
                kernel: RobustKernel::None,
            }));
        }
        for (i, &k) in held_biases.iter().enumerate() {
            let bias = m - bias0 + i;
            graph.add(Factor::BiasPrior(BiasPriorFactor { bias, mean: self.values.bias(k), sigma: HELD_SIGMA }));
        }
        *report = StepReport {
            window_poses: free_poses.len(),
            window_biases: m - bias0,
            held: held_poses.len() + held_biases.len(),
            factors: graph.factors.len(),
            batch: report.batch,
        };
        if graph.factors.is_empty() {
            return Ok(());
        }
        let params = LmParams { max_iterations: self.config.window_iterations, ..self.batch_params };
        let (solved, _) = graph.optimize(&values, &params)?;
        for (i, &k) in free_poses.iter().enumerate() {
            self.values.poses[k] = solved.poses[i];
        }
        self.values.biases[bias0..m].copy_from_slice(&solved.biases[..m - bias0]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::pose_graph::BetweenFactor;

    /// Three laps of a 20-pose square with noisy odometry, each pose closed against the same
    /// corner one lap before, stepped as a robot would: the steps' guesses and factors.
    fn laps() -> Vec<(Pose2, Vec<Factor>)> {
        let truth: Vec<Pose2> = (0..60)
            .map(|k| {
                let (side, along) = ((k % 20) / 5, (k % 5) as f64);
                let yaw = side as f64 * std::f64::consts::FRAC_PI_2;
                let corner = [(0.0, 0.0), (5.0, 0.0), (5.0, 5.0), (0.0, 5.0)][side];
                Pose2::new(corner.0 + along * yaw.cos(), corner.1 + along * yaw.sin(), yaw)
            })
            .collect();
        let mut seed = 7u64;
        let mut noise = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.1
        };
        let sigmas = NoiseModel::from_sigmas(0.05, 0.05, 0.02);
        let between = |a: usize, b: usize, z: Pose2| {
            Factor::Between(BetweenFactor { key1: a, key2: b, measured: z, noise: sigmas, kernel: RobustKernel::None })
        };
        let mut estimate = vec![truth[0]];
        let mut steps = vec![(
            truth[0],
            vec![Factor::Prior(PriorFactor { key: 0, prior: truth[0], noise: sigmas, kernel: RobustKernel::None })],
        )];
        for k in 1..truth.len() {
            let z = truth[k - 1].between(&truth[k]).retract(&crate::geometry::Tangent::new(noise(), noise(), noise()));
            let guess = estimate[k - 1].compose(&z);
            estimate.push(guess);
            let mut factors = vec![between(k - 1, k, z)];
            if k >= 20 {
                factors.push(between(k - 20, k, truth[k - 20].between(&truth[k])));
            }
            steps.push((guess, factors));
        }
        steps
    }

    fn run(config: SmootherConfig) -> FixedLagSmoother {
        let mut s = FixedLagSmoother::new(config, LmParams::default());
        for (guess, factors) in laps() {
            s.update(&[guess], &[], &factors).unwrap();
        }
        s
    }

    /// The whole graph the smoother holds, and the steps' guesses (dead reckoning).
    fn graph(s: &FixedLagSmoother) -> (PoseGraph, Values) {
        let mut g = PoseGraph::new();
        g.factors = s.factors().to_vec();
        (g, Values { poses: laps().into_iter().map(|(p, _)| p).collect(), biases: Vec::new() })
    }

    fn error(s: &FixedLagSmoother) -> f64 {
        graph(s).0.error(s.values())
    }

    fn optimum(s: &FixedLagSmoother) -> f64 {
        let (mut g, guesses) = graph(s);
        g.optimize(&guesses, &LmParams::default()).unwrap().1.final_error
    }

    /// Forty steps, then the 41st (with a loop closure to pose 20): the estimate before it, and
    /// what the step did.
    fn the_41st_step(config: SmootherConfig) -> (FixedLagSmoother, Values, StepReport) {
        let mut s = FixedLagSmoother::new(config, LmParams::default());
        let steps = laps();
        for (guess, factors) in &steps[..40] {
            s.update(&[*guess], &[], factors).unwrap();
        }
        let before = s.values().clone();
        let r = s.update(&[steps[40].0], &[], &steps[40].1).unwrap();
        (s, before, r)
    }

    #[test]
    fn a_window_over_every_step_is_the_batch_solve() {
        let s = run(SmootherConfig { window: 1000, batch_every: 1000, window_iterations: 100, ..Default::default() });
        let (e, best) = (error(&s), optimum(&s));
        assert!((e - best).abs() <= 1e-6 * best, "{e} against {best}");
    }

    #[test]
    fn the_same_steps_give_the_same_estimate_whatever_the_batch_thread_took() {
        let config = SmootherConfig { window: 5, batch_every: 7, ..Default::default() };
        let (mut a, mut b) = (run(config), run(config));
        a.finish().unwrap();
        b.finish().unwrap();
        assert_eq!(a.values(), b.values());
    }

    #[test]
    fn a_step_moves_only_the_window() {
        // A loop closure to pose 20 moves the window's poses (36-40), not the ones it holds (35,
        // and 16-20 that the window's loop closures reach) nor the rest.
        let config = SmootherConfig { window: 5, batch_every: usize::MAX, reach: None, ..Default::default() };
        let (s, before, r) = the_41st_step(config);
        assert_eq!((r.window_poses, r.held), (5, 6));
        assert_eq!(&s.values().poses[..36], &before.poses[..36]);
        assert_ne!(s.values().poses[39], before.poses[39]);
    }

    #[test]
    fn a_loop_closure_frees_its_far_end_and_the_neighbours_within_reach() {
        let config = SmootherConfig { window: 5, batch_every: usize::MAX, reach: Some(1), ..Default::default() };
        let (s, before, r) = the_41st_step(config);
        // The window (36-40), and with one neighbour each side the far ends of its loop
        // closures (16-20: 15-21) and of its first odometry factor (35: 34-35).
        assert_eq!(r.window_poses, 5 + 7 + 2);
        assert_ne!(s.values().poses[20], before.poses[20]);
        assert_eq!(&s.values().poses[..15], &before.poses[..15]);
        assert_eq!(&s.values().poses[22..34], &before.poses[22..34]);
    }

    #[test]
    fn the_batch_solves_bring_the_estimate_to_the_optimum() {
        let mut s = run(SmootherConfig { window: 5, batch_every: 10, ..Default::default() });
        let live = error(&s);
        s.finish().unwrap();
        let (finished, best) = (error(&s), optimum(&s));
        let (g, guesses) = graph(&s);
        let dead_reckoning = g.error(&guesses);
        eprintln!("dead reckoning {dead_reckoning}, live {live}, finished {finished}, optimum {best}");
        assert!(finished <= live + 1e-9, "{finished} after the last batch, {live} before");
        // The last batch lacks the last steps' loop closures on the older poses: within a few
        // percent of the optimum, where dead reckoning is far off.
        assert!(finished <= 1.05 * best && dead_reckoning > 100.0 * best, "{finished} against the optimum {best}");
    }

    #[test]
    fn a_factor_on_a_pose_not_added_is_an_error() {
        let mut s = FixedLagSmoother::new(SmootherConfig::default(), LmParams::default());
        let f = laps()[1].1[0];
        assert_eq!(s.update(&[Pose2::IDENTITY], &[], &[f]), Err(GraphError::MissingPose(1, 1)));
        assert!(s.values().is_empty() && s.factors().is_empty(), "a refused step added nothing");
    }
}
