//! The optimal control problem: plain data plus [`OcpDefinition::validate`].

use crate::error::OcpError;
use alloc::format;
use alloc::string::ToString;
use alloc::vec;
use alloc::vec::Vec;

/// Lower and upper bounds on a vector (`-inf` / `+inf` for a missing side).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds<const N: usize> {
    /// Lower bounds.
    pub lower: [f64; N],
    /// Upper bounds.
    pub upper: [f64; N],
}

impl<const N: usize> Bounds<N> {
    /// `-limit <= v <= limit` componentwise.
    pub fn symmetric(limit: [f64; N]) -> Self {
        let mut lower = limit;
        for l in lower.iter_mut() {
            *l = -*l;
        }
        Bounds {
            lower,
            upper: limit,
        }
    }
}

/// How a state bound is enforced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Softening {
    /// A hard constraint: the QP is infeasible if it cannot be met.
    Hard,
    /// A soft constraint with one slack `s >= 0` per stage, penalised in the cost by
    /// `linear_weight * s + quadratic_weight * s^2`. With `linear_weight` larger than the
    /// constraint's multiplier the penalty is exact: the slack stays zero whenever the hard
    /// version is feasible (MATLAB's ECR idea).
    Soft {
        /// Weight of the L1 (exact) penalty.
        linear_weight: f64,
        /// Weight of the quadratic penalty (keeps the QP strictly convex in the slack).
        quadratic_weight: f64,
    },
}

/// A bound `lower <= x[index] <= upper` on stages `1..=Hp` (the initial state is measured, so
/// it is not constrained).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateBound {
    /// Index into the state vector.
    pub index: usize,
    /// Lower bound (`f64::NEG_INFINITY` for none).
    pub lower: f64,
    /// Upper bound (`f64::INFINITY` for none).
    pub upper: f64,
    /// Hard or soft.
    pub softening: Softening,
}

/// Which stages an output cost term applies to. Stage `i` (`1..=Hp`) evaluates the output at
/// `(x(i), u(i))`, `u(i)` the move of stage `i` (at `Hp` the last move, as the terminal cost).
/// Stage 0 is left out as it is for `Q`: its state is the measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputStages {
    /// Stages `1..Hp` (not `Hp`).
    Stage,
    /// Stage `Hp` only.
    Terminal,
    /// Stages `1..=Hp`.
    Both,
}

impl OutputStages {
    /// Whether stage `i` (`1..=hp`) carries the term.
    #[inline]
    pub fn contains(self, i: usize, hp: usize) -> bool {
        match self {
            OutputStages::Stage => i < hp,
            OutputStages::Terminal => i == hp,
            OutputStages::Both => true,
        }
    }
}

/// A nonlinear least-squares cost term `weight * (y_k(x(i), u(i)) - reference)^2` on model
/// output `k` ([`generated::Outputs`]), summed over its [`OutputStages`]. The QP takes its
/// Gauss-Newton Hessian `2 weight J' J` and gradient `2 weight J' (y - reference)` with the
/// exact Jacobian `J = [dy/dx, dy/du]` at the iterate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputCost {
    /// Index into the model's outputs (0 is the energy `T + V`).
    pub output: usize,
    /// Weight `>= 0`.
    pub weight: f64,
    /// Reference value of the output.
    pub reference: f64,
    /// Stages.
    pub stages: OutputStages,
}

/// A bound `lower <= y_k(x(i), u(i)) <= upper` on model output `k`, linearised in the QP
/// (`lower <= y + J_x dx(i) + J_u dv <= upper`, exact Jacobians), hard or soft (one slack per
/// stage, as [`StateBound`]).
///
/// Soft bounds apply at stages `1..=Hp` (as state bounds). Hard bounds apply at stages
/// `0..=Hp`: at stage 0 the applied move acts, so an output of the input (the motor's power
/// `tau1 theta0_dot`) is bounded for the move sent to the plant as well; an output of the state
/// alone is fixed at stage 0 by the measurement, so a hard bound on it must hold at the
/// measurement (else the QP is infeasible and the controller falls back): bound such outputs
/// softly when the start may violate them.
///
/// These are the samples only: between them the input is held while the state moves, so an
/// output such as the motor's power can leave its bound there. With
/// [`OcpDefinition::output_bound_points`] `= P > 1` every bound is also imposed at the
/// `P - 1` interior points `t_i + k Ts / P` of each interval `i = 0..Hp` (the state there from
/// the interval's RK4 chain, [`crate::rk4_with_state_input_sensitivities_at_points`]), linearised
/// with the exact Jacobian `[dy/dx S_x, dy/dx S_u + dy/du]` on `(x(i), u(i))`, `S` the point's
/// sensitivity to the interval's start state and held input: hard bounds on every interval,
/// soft ones sharing the slack of stage `i` (interval 0: stage 1's), so that one slack per
/// stage and bound covers the node and the interval after it, with the same exact L1 penalty,
/// and the QP has no more variables than with `P = 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputBound {
    /// Index into the model's outputs.
    pub output: usize,
    /// Lower bound (`f64::NEG_INFINITY` for none).
    pub lower: f64,
    /// Upper bound (`f64::INFINITY` for none).
    pub upper: f64,
    /// Hard or soft.
    pub softening: Softening,
}

/// Cost terms and bounds on the model's outputs. Empty by default: the OCP is then exactly the
/// quadratic one, and any model can be used. With terms, the solver needs the model's
/// [`generated::Outputs`] ([`crate::SqpSolver::with_outputs`],
/// [`crate::NmpcController::with_outputs`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputTerms {
    /// Nonlinear least-squares cost terms.
    pub costs: Vec<OutputCost>,
    /// Bounds.
    pub bounds: Vec<OutputBound>,
}

impl OutputTerms {
    /// Whether there are no terms.
    pub fn is_empty(&self) -> bool {
        self.costs.is_empty() && self.bounds.is_empty()
    }
}

/// The terminal cost on `z = [x(Hp) - r(Hp); u(Hp-1) - u_ref]`.
#[derive(Clone, Debug, PartialEq)]
pub enum TerminalCost {
    /// None: stage `Hp` carries the stage weight `Q` like every other stage (the seed).
    None,
    /// The discrete LQR cost-to-go at the reference (computed by [`crate::lqr`] from the
    /// model's linearisation there, for the same `Q`, `R`, `Ts` and substeps). It replaces
    /// the stage cost at `Hp`.
    Lqr,
    /// The LQR cost-to-go of [`TerminalCost::Lqr`] multiplied by a factor `lambda >= 1`.
    ///
    /// The quadratic cost-to-go is exact only near the reference; far from it (the pendulum
    /// hanging, the arm fast) it underestimates the true cost-to-go so much that, with
    /// `Hp = 10`, a plan that ends short of the upright with a large arm velocity ("swing up
    /// later") is a stationary point, and the closed loop never swings up. Weighting the
    /// terminal cost by `lambda > 1` is the standard remedy: it enlarges the domain of
    /// attraction of MPC without a terminal constraint (Limon, Alamo, Salas, Camacho, IEEE TAC
    /// 51(5), 2006). Near the reference the first move changes little (the LQR tail is
    /// overweighted, not changed in shape).
    ScaledLqr(f64),
    /// The LQR cost-to-go of [`TerminalCost::Lqr`] times a factor, *added* to the stage cost
    /// at `Hp` (stage `Hp` pays `||x(Hp) - r||_Q^2 + lambda z' P z`), as the usual CasADi /
    /// acados NMPC formulations write it (`x' (P + Q) x` with `P` the DARE solution). With
    /// factor 1 this is the formulation with no tuned factor: `P` is the exact cost-to-go of
    /// the linearised tail and the extra `Q` is the stage cost that the finite horizon would
    /// otherwise drop at `Hp`. See the crate docs for the closed-loop measurements behind the
    /// default.
    LqrPlusStage(f64),
    /// A given symmetric `(NX+NU) x (NX+NU)` matrix, row-major. It replaces the stage cost at
    /// `Hp`.
    Matrix(Vec<f64>),
}

/// The control horizon as move blocking (MATLAB `nlmpc`'s `ControlHorizon`): which stages share
/// one free input move.
///
/// The input is constant within each block and changes only at block starts. The input-rate
/// weight `R` and bound apply to the changes between consecutive moves (at the block starts),
/// the first one against the input applied last.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ControlHorizon {
    /// `m` free moves (`1 <= m <= Hp`), MATLAB's scalar form: blocks of lengths
    /// `1, ..., 1, Hp - m + 1` (the input is held from stage `m - 1` on).
    Moves(usize),
    /// The block lengths, MATLAB's vector form: each `>= 1`, summing to `Hp`; one free move per
    /// block. `Moves(m)` is `Blocks([1, ..., 1, Hp - m + 1])`.
    Blocks(Vec<usize>),
}

impl From<usize> for ControlHorizon {
    fn from(m: usize) -> Self {
        ControlHorizon::Moves(m)
    }
}

impl ControlHorizon {
    /// Number of free moves.
    pub fn moves(&self) -> usize {
        match self {
            ControlHorizon::Moves(m) => *m,
            ControlHorizon::Blocks(b) => b.len(),
        }
    }

    /// The block lengths for prediction horizon `hp` (of a validated layout).
    pub fn block_lengths(&self, hp: usize) -> Vec<usize> {
        match self {
            ControlHorizon::Moves(m) => {
                let mut b = vec![1; m.saturating_sub(1)];
                b.push(hp + 1 - (*m).min(hp));
                b
            }
            ControlHorizon::Blocks(b) => b.clone(),
        }
    }

    /// Checks the layout against `hp`.
    pub fn validate(&self, hp: usize) -> Result<(), OcpError> {
        match self {
            ControlHorizon::Moves(hc) => {
                if hp == 0 || *hc == 0 || *hc > hp {
                    return Err(OcpError::Horizons { hp, hc: *hc });
                }
            }
            ControlHorizon::Blocks(b) => {
                let why = if b.is_empty() {
                    Some("at least one block is needed".to_string())
                } else if let Some(k) = b.iter().position(|&l| l == 0) {
                    Some(format!(
                        "block {k} has length 0 (each block needs >= 1 sample)"
                    ))
                } else {
                    let sum = b.iter().fold(0usize, |a, &l| a.saturating_add(l));
                    (sum != hp).then(|| {
                        format!("the block lengths sum to {sum}, not to the prediction horizon Hp = {hp}")
                    })
                };
                if let Some(why) = why {
                    return Err(OcpError::Blocks {
                        blocks: b.clone(),
                        why,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Which stabilising gain the prediction feeds back ([`PredictionFeedback`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeedbackGain {
    /// The upright (reference) discrete LQR gain ([`crate::lqr::state_feedback_gain`]: stage
    /// weight `Q`, the OCP's `R` taken as a weight on `u`), the same at every stage.
    Lqr,
    /// A time-varying LQR along the current linearisation: the backward Riccati recursion
    /// `K(i) = -(R + B(i)' P(i+1) B(i))^-1 B(i)' P(i+1) A(i)`,
    /// `P(i) = Q + (A(i) + B(i) K(i))' P(i+1) (A(i) + B(i) K(i)) + K(i)' R K(i)` from `P(Hp)` the
    /// reference LQR cost-to-go of [`FeedbackGain::Lqr`] (so near the reference `K(i)` is the
    /// LQR gain), `Q` the stage weight and the OCP's `R` taken as a weight on `u`. Recomputed
    /// at every linearisation (the RTI preparation), without allocation.
    Tvlqr,
}

/// Pre-stabilised ("closed-loop paradigm") predictions (Rossiter, Kouvaritakis and Rice,
/// Automatica 34(1), 1998): the input of stage `i` in the QP is
/// `u(i) = ubar(i) + K(i) (x(i) - xbar(i)) + dw(c(i))`, with `(xbar, ubar)` the current iterate,
/// `K(i)` a stabilising gain ([`FeedbackGain`]) and `dw(0..n)` the only free decision variables,
/// one per block of [`Self::offsets`] (`c(i)` the block of stage `i`). The QP's step is that
/// two- (or `n`-) dimensional family; the states follow the closed-loop linearised dynamics
/// `dx(i+1) = (A(i) + B(i) K(i)) dx(i) + B(i) dw(c(i)) + defect`.
///
/// The iterate keeps one input per stage (the OCP's [`OcpDefinition::control_horizon`] must be
/// `Hp` moves): cost, rate weight and bounds apply to every stage's input as for `Hc = Hp`.
/// Input (and rate) bounds become general rows on `dw`. A stage whose planned input sits on
/// a bound gets a zero gain for that input (the clamped rows of control-limited DDP, Tassa,
/// Mansard and Todorov, ICRA 2014), so that the feedback does not push a saturated input
/// through its bound.
///
/// [`Self::region`] restricts the feedback to the neighbourhood of the reference: a stage whose
/// planned state has an LQR cost-to-go `(xbar(i) - r(i))' P (xbar(i) - r(i))` above it gets a
/// zero gain (there the offsets are plain held moves, as without feedback), so that far from
/// the reference (the swing-up) the prediction is the open-loop one, and near it the LQR
/// plus the offsets.
#[derive(Clone, Debug, PartialEq)]
pub struct PredictionFeedback {
    /// The free offsets as a move-blocking layout on `Hp` (`Moves(2)` is blocks `[1, Hp - 1]`).
    pub offsets: ControlHorizon,
    /// The gain.
    pub gain: FeedbackGain,
    /// The largest LQR cost-to-go (of [`FeedbackGain::Lqr`]'s `P`) at which a stage is fed
    /// back, `> 0` (`f64::INFINITY`: every stage).
    pub region: f64,
    /// Whether the output cost terms ([`OutputTerms::costs`]) apply only at stages outside the
    /// region (judged at the iterate, like the gains): the energy shaping of the swing-up off
    /// where the LQR takes over.
    pub output_costs_outside: bool,
    /// With [`FeedbackGain::Lqr`]: the policy at stages outside the region, instead of zero
    /// (`None`: zero, plain held moves there).
    pub pump: Option<EnergyPump>,
}

/// An energy-pumping policy for the stages outside the feedback region of
/// [`FeedbackGain::Lqr`] (Astrom and Furuta, Automatica 36(2), 2000): with `E(x)` and `s(x)`
/// two outputs of the model ([`crate::OutputEval`]),
/// `u[input](x) = limit tanh(gain (target - E(x)) s(x) / limit)` and the other inputs zero, its
/// gain `K(i) = d u / d x` exact from the output Jacobians. `E` is the energy to bring to
/// `target`, `s` the phase: an input with the sign of `s` raises `E` (for the Furuta pendulum
/// `pendulum_energy` and `pump_phase = -theta1_dot cos(theta1)`). The outputs are evaluated
/// at `u = 0` and must not depend on `u`. The prediction then swings up under the pump and the
/// free offsets correct it; near the reference the LQR takes over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnergyPump {
    /// Output index of the energy `E`.
    pub energy: usize,
    /// Output index of the phase `s`.
    pub phase: usize,
    /// The energy to pump to.
    pub target: f64,
    /// `gain >= 0`: input per unit of energy error times phase, at small errors.
    pub gain: f64,
    /// `limit > 0`: the policy's largest input (a smooth saturation, below the input bound so
    /// that the offsets keep room).
    pub limit: f64,
    /// The input that pumps.
    pub input: usize,
}

impl EnergyPump {
    /// The policy's input from `E` and `s`.
    pub fn input(&self, e: f64, s: f64) -> f64 {
        self.limit * crate::math::tanh(self.gain * (self.target - e) * s / self.limit)
    }

    /// The policy's input and its gradient on the state from `E`, `s` and their gradients.
    pub fn policy<const NX: usize>(
        &self,
        (e, de): (f64, &[f64; NX]),
        (s, ds): (f64, &[f64; NX]),
    ) -> (f64, [f64; NX]) {
        let err = self.target - e;
        let t = crate::math::tanh(self.gain * err * s / self.limit);
        let slope = self.gain * (1.0 - t * t);
        (
            self.limit * t,
            core::array::from_fn(|l| slope * (err * ds[l] - s * de[l])),
        )
    }
}

/// The OCP (seed eq. 22 with an optional terminal term):
/// `J = sum_{i=1}^{Hp} ||x(i) - r(i)||_Q^2 + sum_{j=0}^{Hc-1} ||dv(j)||_R^2`, `dv(j) = v(j) -
/// v(j-1)`, `v(-1)` the input applied last, `u(i) = v(b(i))` with `b(i)` the block of stage `i`
/// ([`ControlHorizon`]; for a scalar `Hc`, `b(i) = min(i, Hc - 1)`), subject to the
/// RK4-discretised dynamics and the bounds. See the crate docs for the full statement.
#[derive(Clone, Debug, PartialEq)]
pub struct OcpDefinition<const NX: usize, const NU: usize> {
    /// Sampling time `Ts` in seconds.
    pub ts: f64,
    /// RK4 substeps per sampling interval.
    pub substeps: usize,
    /// Prediction horizon `Hp` (samples).
    pub prediction_horizon: usize,
    /// Control horizon: the number of free input moves `Hc` (`1 <= Hc <= Hp`) or the block
    /// lengths (move blocking, [`ControlHorizon`]).
    pub control_horizon: ControlHorizon,
    /// `Q`, symmetric positive semidefinite, row-major.
    pub state_weight: [[f64; NX]; NX],
    /// `R` on `du`, symmetric positive definite.
    pub input_rate_weight: [[f64; NU]; NU],
    /// Terminal cost.
    pub terminal_cost: TerminalCost,
    /// Constant reference `r` (the controller can also be given a trajectory).
    pub reference: [f64; NX],
    /// Input at the reference equilibrium (used by the terminal cost only).
    pub input_reference: [f64; NU],
    /// Bounds on `u` (hard).
    pub input_bounds: Option<Bounds<NU>>,
    /// Bounds on `du` per sample (hard).
    pub input_rate_bounds: Option<Bounds<NU>>,
    /// Bounds on states, hard or soft.
    pub state_bounds: Vec<StateBound>,
    /// Nonlinear least-squares costs and bounds on the model's outputs (none by default).
    pub outputs: OutputTerms,
    /// Points per sampling interval at which each output bound is imposed, `>= 1`: `1` (the
    /// default) at the shooting nodes only; `P > 1` also at the `P - 1` interior points
    /// `t_i + k Ts / P` of every interval (see [`OutputBound`]), `P - 1` more QP rows per
    /// interval and bound side. `P` a divisor of [`Self::substeps`] puts the points on the RK4
    /// substep grid; other points cost one more RK4 step with sensitivities each.
    pub output_bound_points: usize,
    /// Pre-stabilised predictions with a few free offsets (none by default: the moves of
    /// [`Self::control_horizon`] are the QP's free variables).
    pub prediction_feedback: Option<PredictionFeedback>,
}

fn diag<const N: usize>(d: [f64; N]) -> [[f64; N]; N] {
    let mut m = [[0.0; N]; N];
    for i in 0..N {
        m[i][i] = d[i];
    }
    m
}

impl OcpDefinition<4, 1> {
    /// The seed's Q1 (section 6.1).
    pub const Q1: [f64; 4] = [0.1, 0.9, 7.0, 1.0];
    /// The seed's Q2 (section 6.3).
    pub const Q2: [f64; 4] = [2.5, 0.9, 7.0, 1.0];
    /// The seed's Q3 (section 6.3), used from 6.3 on.
    pub const Q3: [f64; 4] = [4.0, 0.9, 9.0, 1.0];
    /// Default RK4 substeps per 50 ms interval (chosen by closed-loop effect, see the crate
    /// docs and BENCHMARKS-nmpc.md).
    pub const DEFAULT_SUBSTEPS: usize = 2;
    /// Factor of the scenario files' `terminal_cost = "lqr"` ([`TerminalCost::ScaledLqr`], the
    /// cost-to-go *in place of* the stage cost at `Hp`, the earlier default): the smallest round
    /// factor with which plain RTI swings up with Q1, Q2 and Q3 (factor 1 leaves Q1 at the
    /// bottom). The default now keeps the stage cost and adds the cost-to-go
    /// ([`TerminalCost::LqrPlusStage`]), which needs no factor.
    pub const TERMINAL_SCALE: f64 = 2.0;

    /// The default Furuta swing-up configuration: `Ts = 0.05`, `Hp = Hc = 10`, `Q = Q3`,
    /// `R = 0.01` on `du`, `|u| <= 0.35`, `r = [0, 0, pi, 0]`, and the discrete LQR cost-to-go
    /// at the upright point added to the stage cost at `Hp` ([`TerminalCost::LqrPlusStage`],
    /// factor 1). The seed's `Hc = 2` without terminal cost never swings up (see
    /// [`Self::seed_exact`]).
    pub fn furuta_default() -> Self {
        OcpDefinition {
            ts: 0.05,
            substeps: Self::DEFAULT_SUBSTEPS,
            prediction_horizon: 10,
            control_horizon: ControlHorizon::Moves(10),
            state_weight: diag(Self::Q3),
            input_rate_weight: [[0.01]],
            terminal_cost: TerminalCost::LqrPlusStage(1.0),
            reference: [0.0, 0.0, core::f64::consts::PI, 0.0],
            input_reference: [0.0],
            input_bounds: Some(Bounds::symmetric([0.35])),
            input_rate_bounds: None,
            state_bounds: Vec::new(),
            outputs: OutputTerms::default(),
            output_bound_points: 1,
            prediction_feedback: None,
        }
    }

    /// The seed's settings as written: `Hp = 10`, `Hc = 2`, no terminal cost, `Q3`, `R = 0.01`
    /// on `du`, `|u| <= 0.35`. From hanging at rest it stays near the bottom.
    pub fn seed_exact() -> Self {
        OcpDefinition {
            control_horizon: ControlHorizon::Moves(2),
            terminal_cost: TerminalCost::None,
            ..Self::furuta_default()
        }
    }

    /// The seed's section 6.6 output bound `|theta1_dot| <= 14.5 rad/s`, soft with an exact
    /// penalty.
    pub fn theta1_rate_bound_soft() -> StateBound {
        StateBound {
            index: 3,
            lower: -14.5,
            upper: 14.5,
            softening: Softening::Soft {
                linear_weight: 1.0e3,
                quadratic_weight: 1.0,
            },
        }
    }
}

impl<const NX: usize, const NU: usize> OcpDefinition<NX, NU> {
    /// Number of free input moves `Hc` (one per block).
    #[inline]
    pub fn moves(&self) -> usize {
        self.control_horizon.moves()
    }

    /// Stage `i`'s free input index under move blocking: `min(i, Hc - 1)` for a scalar `Hc`,
    /// the block holding stage `i` for block lengths (the last block for `i >= Hp`).
    #[inline]
    pub fn block_of(&self, i: usize) -> usize {
        match &self.control_horizon {
            ControlHorizon::Moves(m) => i.min(m.saturating_sub(1)),
            ControlHorizon::Blocks(b) => {
                let mut end = 0;
                for (k, &len) in b.iter().enumerate() {
                    end += len;
                    if i < end {
                        return k;
                    }
                }
                b.len().saturating_sub(1)
            }
        }
    }

    /// First stage of block `j` (`0..Hc`).
    #[inline]
    pub fn block_start(&self, j: usize) -> usize {
        match &self.control_horizon {
            ControlHorizon::Moves(m) => j.min(m.saturating_sub(1)),
            ControlHorizon::Blocks(b) => b[..j.min(b.len())].iter().sum(),
        }
    }

    /// Number of stages of block `j` (`0..Hc`).
    #[inline]
    pub fn block_len(&self, j: usize) -> usize {
        match &self.control_horizon {
            ControlHorizon::Moves(m) if j + 1 < *m => 1,
            ControlHorizon::Moves(m) => (self.prediction_horizon + 1).saturating_sub(*m),
            ControlHorizon::Blocks(b) => b.get(j).copied().unwrap_or(0),
        }
    }

    /// The move of every stage `0..Hp` (`block_of` as a table).
    pub fn stage_moves(&self) -> Vec<usize> {
        (0..self.prediction_horizon)
            .map(|i| self.block_of(i))
            .collect()
    }

    /// Checks every field; the solver and controller constructors call it.
    pub fn validate(&self) -> Result<(), OcpError> {
        if !(self.ts.is_finite() && self.ts > 0.0) {
            return Err(OcpError::SamplingTime(self.ts));
        }
        if self.substeps == 0 {
            return Err(OcpError::Substeps);
        }
        if self.output_bound_points == 0 {
            return Err(OcpError::OutputBoundPoints);
        }
        let hp = self.prediction_horizon;
        if hp == 0 {
            return Err(OcpError::Horizons {
                hp,
                hc: self.moves(),
            });
        }
        self.control_horizon.validate(hp)?;
        if let Some(pf) = &self.prediction_feedback {
            pf.offsets.validate(hp)?;
            if pf.region.is_nan() || pf.region <= 0.0 {
                return Err(OcpError::Weight("prediction_feedback region"));
            }
            if let Some(p) = &pf.pump {
                if !(p.gain >= 0.0 && p.gain.is_finite()) {
                    return Err(OcpError::EnergyPump("gain must be finite and >= 0"));
                }
                if !(p.limit > 0.0 && p.limit.is_finite()) {
                    return Err(OcpError::EnergyPump("limit must be finite and > 0"));
                }
                if !p.target.is_finite() {
                    return Err(OcpError::EnergyPump("target must be finite"));
                }
                if p.input >= NU {
                    return Err(OcpError::EnergyPump("input index out of range"));
                }
                if pf.gain != FeedbackGain::Lqr {
                    return Err(OcpError::EnergyPump("needs the \"lqr\" prediction gain"));
                }
            }
            if self.moves() != hp {
                return Err(OcpError::FeedbackLayout {
                    moves: self.moves(),
                    hp,
                });
            }
        }
        check_weight(&self.state_weight, "state_weight Q", false)?;
        check_weight(&self.input_rate_weight, "input_rate_weight R", true)?;
        if let TerminalCost::ScaledLqr(f) | TerminalCost::LqrPlusStage(f) = self.terminal_cost {
            if !(f.is_finite() && f > 0.0) {
                return Err(OcpError::Weight("terminal_cost"));
            }
        }
        if let TerminalCost::Matrix(m) = &self.terminal_cost {
            let n = NX + NU;
            if m.len() != n * n {
                return Err(OcpError::TerminalSize {
                    expected: n * n,
                    found: m.len(),
                });
            }
            for i in 0..n {
                for j in 0..n {
                    let (a, b) = (m[i * n + j], m[j * n + i]);
                    if !a.is_finite() || (a - b).abs() > 1e-12 * (1.0 + a.abs()) {
                        return Err(OcpError::Weight("terminal_cost"));
                    }
                }
                if m[i * n + i] < 0.0 {
                    return Err(OcpError::Weight("terminal_cost"));
                }
            }
        }
        if self
            .reference
            .iter()
            .chain(&self.input_reference)
            .any(|v| !v.is_finite())
        {
            return Err(OcpError::NonFinite("reference"));
        }
        for (name, b) in [
            ("input_bounds", &self.input_bounds),
            ("input_rate_bounds", &self.input_rate_bounds),
        ] {
            if let Some(b) = b {
                for k in 0..NU {
                    check_interval(b.lower[k], b.upper[k], name)?;
                }
            }
        }
        let valid = |w: f64| w.is_finite() && w >= 0.0;
        let check_soft = |s: Softening| match s {
            Softening::Soft {
                linear_weight,
                quadratic_weight,
            } if !valid(linear_weight) || !valid(quadratic_weight) => {
                Err(OcpError::Weight("soft bound penalty"))
            }
            _ => Ok(()),
        };
        for c in &self.outputs.costs {
            if !valid(c.weight) {
                return Err(OcpError::Weight("output cost weight"));
            }
            if !c.reference.is_finite() {
                return Err(OcpError::NonFinite("output cost reference"));
            }
        }
        for b in &self.outputs.bounds {
            check_interval(b.lower, b.upper, "output_bounds")?;
            check_soft(b.softening)?;
        }
        for sb in &self.state_bounds {
            if sb.index >= NX {
                return Err(OcpError::StateIndex {
                    index: sb.index,
                    nx: NX,
                });
            }
            check_interval(sb.lower, sb.upper, "state_bounds")?;
            check_soft(sb.softening)?;
        }
        Ok(())
    }
}

fn check_interval(lo: f64, hi: f64, name: &'static str) -> Result<(), OcpError> {
    if lo.is_nan() || hi.is_nan() || lo > hi || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
        return Err(OcpError::Bounds(name));
    }
    Ok(())
}

fn check_weight<const N: usize>(
    w: &[[f64; N]; N],
    name: &'static str,
    definite: bool,
) -> Result<(), OcpError> {
    for i in 0..N {
        for j in 0..N {
            if !w[i][j].is_finite() || (w[i][j] - w[j][i]).abs() > 1e-12 * (1.0 + w[i][j].abs()) {
                return Err(OcpError::Weight(name));
            }
        }
        if w[i][i] < 0.0 || (definite && w[i][i] <= 0.0) {
            return Err(OcpError::Weight(name));
        }
    }
    Ok(())
}
