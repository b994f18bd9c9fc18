//! An SE(2) pose graph in GTSAM's vocabulary (`Values`, `PriorFactor`, `BetweenFactor`, noise
//! models, robust kernels), optimised by Levenberg-Marquardt on faer's sparse Cholesky.
//!
//! Conventions, written once: poses are right-perturbed, `x <- x * Exp(delta)`, with tangent
//! order (x, y, theta). A prior's error is `Log(prior^-1 x)`; a between factor's is
//! `Log(z^-1 (x1^-1 x2))`, both as in GTSAM, so that errors are directly comparable. The
//! objective is `sum 0.5 rho(|e|^2_Sigma)`, `rho(s) = s` without a robust kernel.
//!
//! Besides poses, `Values` holds scalar biases, each tied to the next by a Gauss-Markov
//! `BiasBetweenFactor`: a compass's slow heading error, tied to poses by `HeadingFactor`s, and a
//! gyro's yaw-rate bias, through which `GyroYawFactor`s turn consecutive poses (as an IMU
//! factor's bias does in GTSAM). In the linear system they come after all the poses.
//!
//! The symbolic factorisation (AMD ordering, elimination tree) is kept while the sparsity
//! pattern is unchanged: across iterations, and across solves while no factor or pose is added.

use crate::geometry::{Mat3, Pose2, Tangent, right_jacobian_inverse, wrap_angle};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use faer::{Mat, Side};
use thiserror::Error;

pub type Key = usize;
/// Index of a scalar bias in `Values::biases`.
pub type BiasKey = usize;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum GraphError {
    #[error("factor refers to pose {0}, but only {1} poses exist")]
    MissingPose(Key, usize),
    #[error("factor refers to bias {0}, but only {1} biases exist")]
    MissingBias(BiasKey, usize),
    #[error("the linear system is not positive definite (unconstrained poses or bad noise models)")]
    NotPositiveDefinite,
    #[error("sparse matrix error: {0}")]
    Sparse(String),
}

/// The current estimate of every pose, indexed by key, and of every scalar bias (a heading's
/// in radians, a gyro's in rad/s).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Values {
    pub poses: Vec<Pose2>,
    pub biases: Vec<f64>,
}

impl Values {
    pub fn insert(&mut self, key: Key, pose: Pose2) {
        if key >= self.poses.len() {
            self.poses.resize(key + 1, Pose2::IDENTITY);
        }
        self.poses[key] = pose;
    }
    pub fn at(&self, key: Key) -> Pose2 {
        self.poses[key]
    }
    pub fn len(&self) -> usize {
        self.poses.len()
    }
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }
    pub fn insert_bias(&mut self, key: BiasKey, bias: f64) {
        if key >= self.biases.len() {
            self.biases.resize(key + 1, 0.0);
        }
        self.biases[key] = bias;
    }
    pub fn bias(&self, key: BiasKey) -> f64 {
        self.biases[key]
    }
}

/// A Gaussian noise model, stored as the square root of its information matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    pub sqrt_information: Mat3,
}

impl NoiseModel {
    pub fn from_sigmas(sx: f64, sy: f64, st: f64) -> Self {
        Self { sqrt_information: Mat3::from_diagonal(&Tangent::new(1.0 / sx, 1.0 / sy, 1.0 / st)) }
    }

    /// From an information matrix (symmetric positive definite).
    pub fn from_information(info: &Mat3) -> Option<Self> {
        let l = info.cholesky()?.l();
        Some(Self { sqrt_information: l.transpose() })
    }

    pub fn from_covariance(cov: &Mat3) -> Option<Self> {
        Self::from_information(&cov.try_inverse()?)
    }

    pub fn information(&self) -> Mat3 {
        self.sqrt_information.transpose() * self.sqrt_information
    }
}

/// Robust kernels on the squared whitened error `s`: `rho(s)` and its weight `rho'(s)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RobustKernel {
    #[default]
    None,
    Huber {
        k: f64,
    },
    Cauchy {
        k: f64,
    },
}

impl RobustKernel {
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::None => s,
            RobustKernel::Huber { k } => {
                let r = s.sqrt();
                if r <= k { s } else { 2.0 * k * r - k * k }
            }
            RobustKernel::Cauchy { k } => k * k * (1.0 + s / (k * k)).ln(),
        }
    }

    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::None => 1.0,
            RobustKernel::Huber { k } => {
                let r = s.sqrt();
                if r <= k { 1.0 } else { k / r }
            }
            RobustKernel::Cauchy { k } => 1.0 / (1.0 + s / (k * k)),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorFactor {
    pub key: Key,
    pub prior: Pose2,
    pub noise: NoiseModel,
    pub kernel: RobustKernel,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BetweenFactor {
    pub key1: Key,
    pub key2: Key,
    pub measured: Pose2,
    pub noise: NoiseModel,
    pub kernel: RobustKernel,
}

impl PriorFactor {
    pub fn error(&self, x: &Pose2) -> Tangent {
        self.prior.local(x)
    }
    /// Error and its Jacobian with respect to the pose.
    pub fn linearize(&self, x: &Pose2) -> (Tangent, Mat3) {
        let e = self.error(x);
        (e, right_jacobian_inverse(&e))
    }
}

impl BetweenFactor {
    pub fn error(&self, x1: &Pose2, x2: &Pose2) -> Tangent {
        self.measured.local(&x1.between(x2))
    }
    /// Error and its Jacobians with respect to the two poses.
    pub fn linearize(&self, x1: &Pose2, x2: &Pose2) -> (Tangent, Mat3, Mat3) {
        let e = self.error(x1, x2);
        let jr_inv = right_jacobian_inverse(&e);
        let j1 = -jr_inv * x2.between(x1).adjoint();
        (e, j1, jr_inv)
    }
}

/// A heading measured with a slowly varying bias: `measured = yaw(x) + b + white noise`. The
/// AHRS heading is absolute, but its error is slow (magnetic disturbances, a wrong
/// declination): with the bias as a variable, many keyframes do not average that error away as
/// if it were independent, and absolute headings (the initial fix, the overhead-image factors)
/// calibrate it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingFactor {
    pub key: Key,
    pub bias: BiasKey,
    pub measured: f64,
    pub sigma: f64,
}

/// A first-order Gauss-Markov step between two biases: `b2 = phi b1 + w`, `w ~ N(0, sigma^2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasBetweenFactor {
    pub bias1: BiasKey,
    pub bias2: BiasKey,
    pub phi: f64,
    pub sigma: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasPriorFactor {
    pub bias: BiasKey,
    pub mean: f64,
    pub sigma: f64,
}

impl HeadingFactor {
    pub fn error(&self, x: &Pose2, b: f64) -> f64 {
        wrap_angle(x.yaw + b - self.measured)
    }
}

/// The turn from `key1` to `key2` as a gyro integrated it over `dt` seconds, reading the true
/// rate plus the bias `bias` (rad/s): `measured = yaw2 - yaw1 + b dt + white noise`. Without
/// the bias a tight turn factor holds the gyro's drift against the compass; with it, the
/// compass and the overhead-image factors calibrate the drift and the turns stay tight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroYawFactor {
    pub key1: Key,
    pub key2: Key,
    pub bias: BiasKey,
    pub measured: f64,
    pub dt: f64,
    pub sigma: f64,
}

impl GyroYawFactor {
    pub fn error(&self, x1: &Pose2, x2: &Pose2, b: f64) -> f64 {
        wrap_angle(x2.yaw - x1.yaw + b * self.dt - self.measured)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Factor {
    Prior(PriorFactor),
    Between(BetweenFactor),
    Heading(HeadingFactor),
    BiasBetween(BiasBetweenFactor),
    BiasPrior(BiasPriorFactor),
    GyroYaw(GyroYawFactor),
}

/// A scalar factor linearised and whitened: residual `e` and the non-zero entries of its
/// Jacobian row (`j[i]` at column `cols[i]`, the first `len` of them).
struct ScalarRow {
    e: f64,
    cols: [usize; 3],
    j: [f64; 3],
    len: usize,
}

/// The variables a factor touches: up to two poses and up to two biases.
pub type Variables = ([Option<Key>; 2], [Option<BiasKey>; 2]);

impl Factor {
    /// The poses and biases it touches.
    pub fn variables(&self) -> Variables {
        match *self {
            Factor::GyroYaw(y) => ([Some(y.key1), Some(y.key2)], [Some(y.bias), None]),
            Factor::Prior(p) => ([Some(p.key), None], [None, None]),
            Factor::Between(b) => ([Some(b.key1), Some(b.key2)], [None, None]),
            Factor::Heading(h) => ([Some(h.key), None], [Some(h.bias), None]),
            Factor::BiasBetween(b) => ([None, None], [Some(b.bias1), Some(b.bias2)]),
            Factor::BiasPrior(p) => ([None, None], [Some(p.bias), None]),
        }
    }

    /// The same factor on other keys: `pose` and `bias` map each old key to its new one.
    pub fn rekeyed(&self, pose: impl Fn(Key) -> Key, bias: impl Fn(BiasKey) -> BiasKey) -> Factor {
        let mut f = *self;
        match &mut f {
            Factor::GyroYaw(y) => (y.key1, y.key2, y.bias) = (pose(y.key1), pose(y.key2), bias(y.bias)),
            Factor::Prior(p) => p.key = pose(p.key),
            Factor::Between(b) => (b.key1, b.key2) = (pose(b.key1), pose(b.key2)),
            Factor::Heading(h) => (h.key, h.bias) = (pose(h.key), bias(h.bias)),
            Factor::BiasBetween(b) => (b.bias1, b.bias2) = (bias(b.bias1), bias(b.bias2)),
            Factor::BiasPrior(p) => p.bias = bias(p.bias),
        }
        f
    }

    /// The scalar factors' rows; `n_poses` places the biases after the poses. Heading's yaw
    /// Jacobian is 1 under the right perturbation, as the bias's is.
    fn scalar_row(&self, values: &Values, n_poses: usize) -> Option<ScalarRow> {
        let bias_col = |b: BiasKey| 3 * n_poses + b;
        match *self {
            Factor::Heading(h) => Some(ScalarRow {
                e: h.error(&values.at(h.key), values.bias(h.bias)) / h.sigma,
                cols: [3 * h.key + 2, bias_col(h.bias), 0],
                j: [1.0 / h.sigma, 1.0 / h.sigma, 0.0],
                len: 2,
            }),
            Factor::BiasBetween(b) => Some(ScalarRow {
                e: (values.bias(b.bias2) - b.phi * values.bias(b.bias1)) / b.sigma,
                cols: [bias_col(b.bias1), bias_col(b.bias2), 0],
                j: [-b.phi / b.sigma, 1.0 / b.sigma, 0.0],
                len: 2,
            }),
            Factor::BiasPrior(p) => Some(ScalarRow {
                e: (values.bias(p.bias) - p.mean) / p.sigma,
                cols: [bias_col(p.bias), 0, 0],
                j: [1.0 / p.sigma, 0.0, 0.0],
                len: 1,
            }),
            Factor::GyroYaw(y) => Some(ScalarRow {
                e: y.error(&values.at(y.key1), &values.at(y.key2), values.bias(y.bias)) / y.sigma,
                cols: [3 * y.key1 + 2, 3 * y.key2 + 2, bias_col(y.bias)],
                j: [-1.0 / y.sigma, 1.0 / y.sigma, y.dt / y.sigma],
                len: 3,
            }),
            Factor::Prior(_) | Factor::Between(_) => None,
        }
    }
}

/// Levenberg-Marquardt settings (GTSAM's defaults where they exist).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LmParams {
    pub max_iterations: usize,
    pub relative_error_tolerance: f64,
    pub absolute_error_tolerance: f64,
    pub initial_lambda: f64,
    pub lambda_factor: f64,
    /// Damp with `lambda diag(H)` (Marquardt) instead of `lambda I` (Levenberg, GTSAM's default).
    pub diagonal_damping: bool,
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            relative_error_tolerance: 1e-5,
            absolute_error_tolerance: 1e-5,
            initial_lambda: 1e-5,
            lambda_factor: 10.0,
            diagonal_damping: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct OptimizeReport {
    pub iterations: usize,
    pub initial_error: f64,
    pub final_error: f64,
    pub symbolic_reused: bool,
}

/// The sparsity pattern of the normal equations and what was derived from it.
struct Structure {
    n_poses: usize,
    n_biases: usize,
    n_factors: usize,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    llt: SymbolicLlt<usize>,
}

/// The factor graph.
#[derive(Default)]
pub struct PoseGraph {
    pub factors: Vec<Factor>,
    structure: Option<Structure>,
}

/// Upper-triangle entries of the 3x3 block (a, b), a <= b, in a fixed order.
fn block_indices(a: usize, b: usize, out: &mut Vec<Pair<usize, usize>>) {
    for i in 0..3 {
        for j in 0..3 {
            if a != b || i <= j {
                out.push(Pair { row: 3 * a + i, col: 3 * b + j });
            }
        }
    }
}

/// Upper-triangle entries of a scalar factor's outer product, in `normal_equations`' order.
fn scalar_indices(r: &ScalarRow, out: &mut Vec<Pair<usize, usize>>) {
    for a in 0..r.len {
        for b in a..r.len {
            let (i, j) = (r.cols[a], r.cols[b]);
            out.push(Pair { row: i.min(j), col: i.max(j) });
        }
    }
}

fn block_values(m: &Mat3, diagonal: bool, out: &mut Vec<f64>) {
    for i in 0..3 {
        for j in 0..3 {
            if !diagonal || i <= j {
                out.push(m[(i, j)]);
            }
        }
    }
}

impl PoseGraph {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn add(&mut self, factor: Factor) {
        self.factors.push(factor);
    }

    pub fn add_prior(&mut self, key: Key, prior: Pose2, noise: NoiseModel) {
        self.add_robust_prior(key, prior, noise, RobustKernel::None);
    }

    /// A prior that a robust kernel limits (a global measurement that may be wrong).
    pub fn add_robust_prior(&mut self, key: Key, prior: Pose2, noise: NoiseModel, kernel: RobustKernel) {
        self.add(Factor::Prior(PriorFactor { key, prior, noise, kernel }));
    }

    /// Removes and returns the factors `pick` selects; the sparsity pattern is built anew.
    pub fn remove_where(&mut self, mut pick: impl FnMut(&Factor) -> bool) -> Vec<Factor> {
        let (removed, kept): (Vec<Factor>, Vec<Factor>) =
            std::mem::take(&mut self.factors).into_iter().partition(|f| pick(f));
        self.factors = kept;
        if !removed.is_empty() {
            self.structure = None;
        }
        removed
    }

    pub fn add_between(&mut self, key1: Key, key2: Key, measured: Pose2, noise: NoiseModel, kernel: RobustKernel) {
        self.add(Factor::Between(BetweenFactor { key1, key2, measured, noise, kernel }));
    }

    fn check(&self, values: &Values) -> Result<(), GraphError> {
        let (n, m) = (values.len(), values.biases.len());
        for f in &self.factors {
            let (poses, biases) = f.variables();
            if let Some(k) = poses.into_iter().flatten().find(|&k| k >= n) {
                return Err(GraphError::MissingPose(k, n));
            }
            if let Some(b) = biases.into_iter().flatten().find(|&b| b >= m) {
                return Err(GraphError::MissingBias(b, m));
            }
        }
        Ok(())
    }

    /// `sum 0.5 rho(|e|^2)` over all factors (GTSAM's `graph.error(values)`).
    pub fn error(&self, values: &Values) -> f64 {
        self.factors
            .iter()
            .map(|f| match f {
                Factor::Prior(p) => {
                    0.5 * p.kernel.rho((p.noise.sqrt_information * p.error(&values.at(p.key))).norm_squared())
                }
                Factor::Between(b) => {
                    let s = (b.noise.sqrt_information * b.error(&values.at(b.key1), &values.at(b.key2))).norm_squared();
                    0.5 * b.kernel.rho(s)
                }
                Factor::Heading(_) | Factor::BiasBetween(_) | Factor::BiasPrior(_) | Factor::GyroYaw(_) => {
                    f.scalar_row(values, values.len()).map_or(0.0, |r| 0.5 * r.e * r.e)
                }
            })
            .sum()
    }

    fn ensure_structure(&mut self, values: &Values) -> Result<bool, GraphError> {
        let (n, m) = (values.len(), values.biases.len());
        if let Some(s) = &self.structure
            && s.n_poses == n
            && s.n_biases == m
            && s.n_factors == self.factors.len()
        {
            return Ok(true);
        }
        let mut idx = Vec::with_capacity(self.factors.len() * 21 + 6 * n);
        for f in &self.factors {
            match *f {
                Factor::Prior(p) => block_indices(p.key, p.key, &mut idx),
                Factor::Between(b) => {
                    let (a, c) = (b.key1.min(b.key2), b.key1.max(b.key2));
                    block_indices(a, a, &mut idx);
                    block_indices(c, c, &mut idx);
                    if a != c {
                        block_indices(a, c, &mut idx);
                    }
                }
                Factor::Heading(_) | Factor::BiasBetween(_) | Factor::BiasPrior(_) | Factor::GyroYaw(_) => {
                    if let Some(r) = f.scalar_row(values, n) {
                        scalar_indices(&r, &mut idx);
                    }
                }
            }
        }
        // Every variable's diagonal, for the damping term (and so that the pattern is complete).
        for k in 0..n {
            block_indices(k, k, &mut idx);
        }
        let dim = 3 * n + m;
        idx.extend((3 * n..dim).map(|i| Pair { row: i, col: i }));
        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(dim, dim, &idx)
            .map_err(|e| GraphError::Sparse(format!("{e:?}")))?;
        let llt =
            SymbolicLlt::try_new(symbolic.as_ref(), Side::Upper).map_err(|e| GraphError::Sparse(format!("{e:?}")))?;
        self.structure =
            Some(Structure { n_poses: n, n_biases: m, n_factors: self.factors.len(), symbolic, argsort, llt });
        Ok(false)
    }

    /// Gauss-Newton system `H = J^T W J`, `g = J^T W e`, as values in the pattern's order.
    fn normal_equations(
        &self,
        values: &Values,
        lambda: f64,
        diagonal_damping: bool,
        h_vals: &mut Vec<f64>,
        g: &mut [f64],
    ) {
        h_vals.clear();
        g.iter_mut().for_each(|x| *x = 0.0);
        let n = values.len();
        let dim = g.len();
        let mut diag = vec![0.0f64; dim];
        let add_g = |g: &mut [f64], k: usize, v: &Tangent| {
            for i in 0..3 {
                g[3 * k + i] += v[i];
            }
        };
        for f in &self.factors {
            match *f {
                Factor::Prior(p) => {
                    let (e, j) = p.linearize(&values.at(p.key));
                    let we = p.noise.sqrt_information * e;
                    let w = p.kernel.weight(we.norm_squared()).sqrt();
                    let (we, wj) = (we * w, p.noise.sqrt_information * j * w);
                    let h = wj.transpose() * wj;
                    block_values(&h, true, h_vals);
                    add_g(g, p.key, &(wj.transpose() * we));
                    for i in 0..3 {
                        diag[3 * p.key + i] += h[(i, i)];
                    }
                }
                Factor::Between(b) => {
                    let (e, j1, j2) = b.linearize(&values.at(b.key1), &values.at(b.key2));
                    let we = b.noise.sqrt_information * e;
                    let w = b.kernel.weight(we.norm_squared()).sqrt();
                    let (we, wj1, wj2) = (we * w, b.noise.sqrt_information * j1 * w, b.noise.sqrt_information * j2 * w);
                    let (h11, h22, h12) = (wj1.transpose() * wj1, wj2.transpose() * wj2, wj1.transpose() * wj2);
                    let (a, c, hac) =
                        if b.key1 <= b.key2 { (b.key1, b.key2, h12) } else { (b.key2, b.key1, h12.transpose()) };
                    let (haa, hcc) = if b.key1 <= b.key2 { (h11, h22) } else { (h22, h11) };
                    block_values(&haa, true, h_vals);
                    block_values(&hcc, true, h_vals);
                    if a != c {
                        block_values(&hac, false, h_vals);
                    }
                    add_g(g, b.key1, &(wj1.transpose() * we));
                    add_g(g, b.key2, &(wj2.transpose() * we));
                    for i in 0..3 {
                        diag[3 * b.key1 + i] += h11[(i, i)];
                        diag[3 * b.key2 + i] += h22[(i, i)];
                    }
                }
                Factor::Heading(_) | Factor::BiasBetween(_) | Factor::BiasPrior(_) | Factor::GyroYaw(_) => {
                    let Some(r) = f.scalar_row(values, n) else { continue };
                    for a in 0..r.len {
                        g[r.cols[a]] += r.j[a] * r.e;
                        diag[r.cols[a]] += r.j[a] * r.j[a];
                        for b in a..r.len {
                            h_vals.push(r.j[a] * r.j[b]);
                        }
                    }
                }
            }
        }
        // Levenberg-Marquardt damping: lambda I (GTSAM's default), or lambda diag(H).
        for k in 0..n {
            let mut d = Mat3::zeros();
            for i in 0..3 {
                d[(i, i)] = lambda * if diagonal_damping { diag[3 * k + i].max(1e-9) } else { 1.0 };
            }
            block_values(&d, true, h_vals);
        }
        h_vals.extend((3 * n..dim).map(|i| lambda * if diagonal_damping { diag[i].max(1e-9) } else { 1.0 }));
    }

    fn solve_step(&self, h_vals: &[f64], g: &[f64]) -> Result<Vec<f64>, GraphError> {
        let s = self.structure.as_ref().expect("structure built");
        let h = SparseColMat::new_from_argsort(s.symbolic.clone(), &s.argsort, h_vals)
            .map_err(|e| GraphError::Sparse(format!("{e:?}")))?;
        let llt = Llt::try_new_with_symbolic(s.llt.clone(), h.as_ref(), Side::Upper)
            .map_err(|_| GraphError::NotPositiveDefinite)?;
        let mut rhs = Mat::from_fn(g.len(), 1, |i, _| -g[i]);
        llt.solve_in_place(rhs.as_mut());
        Ok((0..g.len()).map(|i| rhs[(i, 0)]).collect())
    }

    fn retract_all(values: &Values, delta: &[f64]) -> Values {
        let n = values.len();
        Values {
            poses: values
                .poses
                .iter()
                .enumerate()
                .map(|(k, p)| p.retract(&Tangent::new(delta[3 * k], delta[3 * k + 1], delta[3 * k + 2])))
                .collect(),
            biases: values.biases.iter().enumerate().map(|(j, b)| b + delta[3 * n + j]).collect(),
        }
    }

    fn dimension(values: &Values) -> usize {
        3 * values.len() + values.biases.len()
    }

    /// Levenberg-Marquardt from `initial`.
    pub fn optimize(&mut self, initial: &Values, params: &LmParams) -> Result<(Values, OptimizeReport), GraphError> {
        self.check(initial)?;
        let reused = self.ensure_structure(initial)?;
        let mut values = initial.clone();
        let mut err = self.error(&values);
        let mut report =
            OptimizeReport { initial_error: err, final_error: err, symbolic_reused: reused, iterations: 0 };
        let mut lambda = params.initial_lambda;
        let mut h_vals = Vec::new();
        let mut g = vec![0.0; Self::dimension(initial)];
        while report.iterations < params.max_iterations {
            report.iterations += 1;
            let mut improved = false;
            // Inner loop: raise lambda until a step lowers the error.
            for _ in 0..20 {
                self.normal_equations(&values, lambda, params.diagonal_damping, &mut h_vals, &mut g);
                let step = match self.solve_step(&h_vals, &g) {
                    Ok(s) => s,
                    Err(GraphError::NotPositiveDefinite) if lambda < 1e10 => {
                        lambda *= params.lambda_factor;
                        continue;
                    }
                    Err(e) => return Err(e),
                };
                let candidate = Self::retract_all(&values, &step);
                let new_err = self.error(&candidate);
                if new_err.is_finite() && new_err <= err {
                    let old = err;
                    values = candidate;
                    err = new_err;
                    lambda = (lambda / params.lambda_factor).max(1e-12);
                    improved = old - new_err > params.absolute_error_tolerance
                        && (old - new_err) > params.relative_error_tolerance * old;
                    break;
                }
                lambda *= params.lambda_factor;
                if lambda > 1e10 {
                    break;
                }
            }
            if !improved {
                break;
            }
        }
        report.final_error = err;
        Ok((values, report))
    }

    /// Marginal covariances of `keys` at `values` (undamped information matrix inverted
    /// column by column through the same sparse factorisation).
    pub fn marginal_covariances(&mut self, values: &Values, keys: &[Key]) -> Result<Vec<Mat3>, GraphError> {
        self.check(values)?;
        self.ensure_structure(values)?;
        let mut h_vals = Vec::new();
        let dim = Self::dimension(values);
        let mut g = vec![0.0; dim];
        self.normal_equations(values, 0.0, false, &mut h_vals, &mut g);
        let s = self.structure.as_ref().expect("structure built");
        let h = SparseColMat::new_from_argsort(s.symbolic.clone(), &s.argsort, &h_vals)
            .map_err(|e| GraphError::Sparse(format!("{e:?}")))?;
        let llt = Llt::try_new_with_symbolic(s.llt.clone(), h.as_ref(), Side::Upper)
            .map_err(|_| GraphError::NotPositiveDefinite)?;
        let mut rhs = Mat::<f64>::zeros(dim, 3 * keys.len());
        for (c, &k) in keys.iter().enumerate() {
            for i in 0..3 {
                rhs[(3 * k + i, 3 * c + i)] = 1.0;
            }
        }
        llt.solve_in_place(rhs.as_mut());
        Ok(keys.iter().enumerate().map(|(c, &k)| Mat3::from_fn(|i, j| rhs[(3 * k + i, 3 * c + j)])).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numeric_jacobian(f: impl Fn(&Tangent) -> Tangent) -> Mat3 {
        let h = 1e-6;
        let mut m = Mat3::zeros();
        for k in 0..3 {
            let mut d = Tangent::zeros();
            d[k] = h;
            let p = f(&d);
            d[k] = -h;
            let q = f(&d);
            m.set_column(k, &((p - q) / (2.0 * h)));
        }
        m
    }

    #[test]
    fn factor_jacobians_match_numerical_differentiation() {
        let cases = [
            (Pose2::new(1.0, 2.0, 0.3), Pose2::new(3.0, -1.0, 2.9), Pose2::new(0.5, -0.2, 2.4)),
            (Pose2::new(0.0, 0.0, 3.1), Pose2::new(0.1, 0.0, -3.1), Pose2::new(0.0, 0.1, 0.05)),
            (Pose2::new(-4.0, 2.0, -1.0), Pose2::new(-4.0, 2.0, -1.0), Pose2::IDENTITY),
        ];
        for (x1, x2, z) in cases {
            let b = BetweenFactor {
                key1: 0,
                key2: 1,
                measured: z,
                noise: NoiseModel::from_sigmas(1.0, 1.0, 1.0),
                kernel: RobustKernel::None,
            };
            let (_, j1, j2) = b.linearize(&x1, &x2);
            let n1 = numeric_jacobian(|d| b.error(&x1.retract(d), &x2));
            let n2 = numeric_jacobian(|d| b.error(&x1, &x2.retract(d)));
            assert!((j1 - n1).abs().max() < 1e-6, "{j1} {n1}");
            assert!((j2 - n2).abs().max() < 1e-6, "{j2} {n2}");
            let p = PriorFactor {
                key: 0,
                prior: z,
                noise: NoiseModel::from_sigmas(1.0, 1.0, 1.0),
                kernel: RobustKernel::None,
            };
            let (_, jp) = p.linearize(&x1);
            let np = numeric_jacobian(|d| p.error(&x1.retract(d)));
            assert!((jp - np).abs().max() < 1e-6);
        }
    }

    #[test]
    fn scalar_factor_rows_match_numerical_differentiation() {
        let mut v = Values::default();
        v.insert(0, Pose2::new(1.0, -2.0, 3.1));
        v.insert(1, Pose2::new(2.5, -1.0, -3.0));
        v.insert_bias(0, 0.2);
        v.insert_bias(1, -0.1);
        let factors = [
            Factor::Heading(HeadingFactor { key: 0, bias: 1, measured: -3.0, sigma: 0.01 }),
            Factor::BiasBetween(BiasBetweenFactor { bias1: 0, bias2: 1, phi: 0.9, sigma: 0.02 }),
            Factor::BiasPrior(BiasPriorFactor { bias: 1, mean: 0.05, sigma: 0.03 }),
            // Across the wrap: yaw 3.1 to -3.0 is a turn of +0.18 rad.
            Factor::GyroYaw(GyroYawFactor { key1: 0, key2: 1, bias: 0, measured: 0.1, dt: 2.5, sigma: 0.002 }),
        ];
        let h = 1e-7;
        for f in factors {
            let r = f.scalar_row(&v, 2).unwrap();
            for a in 0..r.len {
                let mut delta = vec![0.0; 8];
                delta[r.cols[a]] = h;
                let plus = f.scalar_row(&PoseGraph::retract_all(&v, &delta), 2).unwrap().e;
                delta[r.cols[a]] = -h;
                let minus = f.scalar_row(&PoseGraph::retract_all(&v, &delta), 2).unwrap().e;
                assert!(((plus - minus) / (2.0 * h) - r.j[a]).abs() < 1e-4 * r.j[a].abs(), "{f:?} column {a}");
            }
        }
    }

    #[test]
    fn a_constant_compass_bias_is_calibrated_by_an_absolute_heading_not_averaged_in() {
        // Straight east at true heading 0, the compass reads 0.12 rad; the first pose's prior
        // knows the heading to 0.01 rad.
        let mut g = PoseGraph::new();
        let mut v = Values::default();
        let n = 30;
        g.add_prior(0, Pose2::IDENTITY, NoiseModel::from_sigmas(0.1, 0.1, 0.01));
        g.add(Factor::BiasPrior(BiasPriorFactor { bias: 0, mean: 0.0, sigma: 0.2 }));
        for k in 0..n {
            v.insert(k, Pose2::new(k as f64, 0.0, 0.12));
            v.insert_bias(k, 0.0);
            g.add(Factor::Heading(HeadingFactor { key: k, bias: k, measured: 0.12, sigma: 0.01 }));
            if k > 0 {
                g.add_between(
                    k - 1,
                    k,
                    Pose2::new(1.0, 0.0, 0.0),
                    NoiseModel::from_sigmas(0.1, 0.1, 0.01),
                    RobustKernel::None,
                );
                g.add(Factor::BiasBetween(BiasBetweenFactor { bias1: k - 1, bias2: k, phi: 0.999, sigma: 0.002 }));
            }
        }
        let (out, _) = g.optimize(&v, &LmParams::default()).unwrap();
        assert!(out.at(n - 1).yaw.abs() < 0.02, "heading {}", out.at(n - 1).yaw);
        assert!((out.bias(n - 1) - 0.12).abs() < 0.02, "bias {}", out.bias(n - 1));
        // The marginals still come out (poses first, biases after them in the system).
        let cov = g.marginal_covariances(&out, &[n - 1]).unwrap();
        assert!(cov[0][(2, 2)].sqrt() < 0.05);
    }

    #[test]
    fn a_gyro_bias_is_learnt_from_the_headings_and_the_turns_stay_tight() {
        // Straight north for 100 s in 2 s steps; the gyro reads 0.02 deg/s too much, the compass
        // (1 deg white) has no bias.
        let bias = 0.02f64.to_radians();
        let (n, dt) = (51, 2.0);
        let mut g = PoseGraph::new();
        let mut v = Values::default();
        g.add_prior(0, Pose2::IDENTITY, NoiseModel::from_sigmas(0.1, 0.1, 0.02));
        g.add(Factor::BiasPrior(BiasPriorFactor { bias: 0, mean: 0.0, sigma: 0.05f64.to_radians() }));
        for k in 0..n {
            v.insert(k, Pose2::new(k as f64, 0.0, bias * dt * k as f64));
            v.insert_bias(k, 0.0);
            let wobble = 0.01 * ((k * 7 % 11) as f64 - 5.0) / 5.0;
            g.add_prior(k, Pose2::new(k as f64, 0.0, wobble), NoiseModel::from_sigmas(1e3, 1e3, 0.0175));
            if k > 0 {
                g.add_between(
                    k - 1,
                    k,
                    Pose2::new(1.0, 0.0, 0.0),
                    NoiseModel::from_sigmas(0.1, 0.1, 1.0),
                    RobustKernel::None,
                );
                g.add(Factor::BiasBetween(BiasBetweenFactor { bias1: k - 1, bias2: k, phi: 1.0, sigma: 1e-6 }));
                let measured = bias * dt;
                g.add(Factor::GyroYaw(GyroYawFactor { key1: k - 1, key2: k, bias: k - 1, measured, dt, sigma: 0.002 }));
            }
        }
        let (out, _) = g.optimize(&v, &LmParams::default()).unwrap();
        assert!((out.bias(0) - bias).abs() < 0.2 * bias, "bias {} deg/s", out.bias(0).to_degrees());
        let worst = (0..n).map(|k| out.at(k).yaw.abs()).fold(0.0, f64::max);
        assert!(worst < 0.3f64.to_radians(), "heading off by {} deg", worst.to_degrees());
    }

    #[test]
    fn a_square_with_noisy_odometry_closes() {
        let mut g = PoseGraph::new();
        let noise = NoiseModel::from_sigmas(0.1, 0.1, 0.05);
        g.add_prior(0, Pose2::IDENTITY, NoiseModel::from_sigmas(1e-3, 1e-3, 1e-3));
        let step = Pose2::new(2.0, 0.0, std::f64::consts::FRAC_PI_2);
        let mut v = Values::default();
        v.insert(0, Pose2::IDENTITY);
        for k in 0..4 {
            g.add_between(k, k + 1, step, noise, RobustKernel::None);
            let drift = Pose2::new(0.1, -0.05, 0.03);
            v.insert(k + 1, v.at(k).compose(&step).compose(&drift));
        }
        g.add_between(4, 0, Pose2::IDENTITY, noise, RobustKernel::None);
        let (out, report) = g.optimize(&v, &LmParams::default()).unwrap();
        assert!(report.final_error < 1e-9, "{report:?}");
        assert!(out.at(2).translation().distance(crate::geometry::Point2::new(2.0, 2.0)) < 1e-6);
        // Marginals grow away from the prior.
        let cov = g.marginal_covariances(&out, &[0, 2]).unwrap();
        assert!(cov[1][(0, 0)] > cov[0][(0, 0)]);
        // Same structure: the symbolic factorisation is reused.
        let (_, again) = g.optimize(&out, &LmParams::default()).unwrap();
        assert!(again.symbolic_reused);
    }
}
