//! Multiple-shooting Gauss-Newton SQP: real-time iteration (`prepare` / `feedback`) and SQP to
//! convergence with a merit-function line search.
//!
//! The solver owns its workspace: the iterate `w = (x(0..=Hp), v(0..Hc), s)`, the
//! linearisation (`Phi(i)`, `A(i)`, `B(i)`), the reference, trial buffers for the line search
//! and the QP. Everything is allocated in [`SqpSolver::new`]; the per-step calls only overwrite.

use crate::discretisation::{
    rk4, rk4_with_sensitivities, rk4_with_state_input_sensitivities,
    rk4_with_state_input_sensitivities_at_points, StateInputSensitivities,
};
use crate::error::NmpcError;
use crate::feedback::Gains;
use crate::lqr;
use crate::outputs::{OutputData, OutputEval};
use crate::problem::{ControlHorizon, OcpDefinition, OutputBound, Softening, TerminalCost};
use crate::qp::{QpBackend, QpData, QpSettings, QpStatus, SparseQp};
use alloc::vec;
use alloc::vec::Vec;
use generated::Model;

/// Settings of the SQP loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SqpSettings {
    /// Iteration cap of [`SqpSolver::solve`].
    pub max_iterations: usize,
    /// Stop when the KKT residual (infinity norm) is below this.
    pub kkt_tolerance: f64,
    /// Stop when the step's infinity norm is below this (progress has stalled).
    pub min_step_norm: f64,
    /// Backtracking on the L1 merit function in [`SqpSolver::solve`]; RTI always takes full
    /// steps.
    pub line_search: bool,
    /// Armijo sufficient-decrease constant.
    pub armijo: f64,
    /// Smallest step fraction the line search tries (it takes it if nothing larger passes).
    pub min_step_fraction: f64,
    /// QP solver settings.
    pub qp: QpSettings,
}

impl Default for SqpSettings {
    fn default() -> Self {
        SqpSettings {
            max_iterations: 50,
            kkt_tolerance: 1e-8,
            min_step_norm: 1e-13,
            line_search: true,
            armijo: 1e-4,
            min_step_fraction: 1.0 / 64.0,
            qp: QpSettings::default(),
        }
    }
}

/// How a solve (one RTI step or an SQP run) ended. Checked in acados's order: non-finite,
/// QP failure, tolerance, small step, iteration limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SqpStatus {
    /// KKT residual below tolerance.
    Converged,
    /// One real-time iteration was taken (a full Gauss-Newton step, not a converged solve).
    RtiStep,
    /// The iteration cap was reached; the iterate is the last accepted one (usable).
    MaxIterations,
    /// The step became negligible before the tolerance was met (usable).
    SmallStep,
    /// The QP failed; the iterate is unchanged.
    QpFailed(QpStatus),
    /// A NaN or infinity appeared in the linearisation or the step; the iterate is unchanged.
    NonFinite,
}

impl SqpStatus {
    /// Whether the iterate after this solve is a plan that can be applied.
    pub fn is_usable(self) -> bool {
        matches!(
            self,
            SqpStatus::Converged
                | SqpStatus::RtiStep
                | SqpStatus::MaxIterations
                | SqpStatus::SmallStep
        )
    }
}

/// What a solve reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SqpReport {
    /// Outcome.
    pub status: SqpStatus,
    /// SQP iterations (QPs solved).
    pub sqp_iterations: usize,
    /// Interior-point iterations summed over the QPs.
    pub qp_iterations: u32,
    /// KKT residual (infinity norm) at the last linearisation point with that QP's multipliers.
    pub kkt_residual: f64,
    /// Cost `J` of the iterate after the solve.
    pub cost: f64,
}

/// The multiple-shooting Gauss-Newton NMPC solver for a model `M`.
pub struct SqpSolver<M, const NX: usize, const NU: usize, const ND: usize> {
    model: M,
    ocp: OcpDefinition<NX, NU>,
    terminal: Option<Vec<f64>>,
    /// Settings (may be changed between calls).
    pub settings: SqpSettings,
    xs: Vec<[f64; NX]>,
    vs: Vec<[f64; NU]>,
    slacks: Vec<f64>,
    phi: Vec<[f64; NX]>,
    a: Vec<[[f64; NX]; NX]>,
    b: Vec<[[f64; NU]; NX]>,
    /// `Bd(i) = dx+/dd` of each interval at the last linearisation, computed once a
    /// disturbance has been set ([`Self::set_disturbance`]).
    bd: Vec<[[f64; ND]; NX]>,
    track_disturbance: bool,
    reference: Vec<[f64; NX]>,
    u_prev: [f64; NU],
    disturbance: [f64; ND],
    trial_xs: Vec<[f64; NX]>,
    trial_vs: Vec<[f64; NU]>,
    trial_slacks: Vec<f64>,
    stationarity: Vec<f64>,
    qp: SparseQp<NX, NU>,
    prepared: bool,
    /// Linearisations since construction ([`Self::linearisations`]).
    linearisations: u64,
    merit_weight: f64,
    /// The model's outputs, when the OCP has output terms.
    outputs: Option<OutputEval<M, NX, NU>>,
    /// Outputs and Jacobians along the iterate, stages `0..=Hp` (flat `i * ny + k`).
    out_y: Vec<f64>,
    out_dydx: Vec<[f64; NX]>,
    out_dydu: Vec<[f64; NU]>,
    /// Interior points per interval at which the output bounds are imposed
    /// (`output_bound_points - 1`, 0 without output bounds), and the outputs there with their
    /// Jacobians on `(x(i), u(i))`, flat `(i * interior + p - 1) * ny + k`.
    interior: usize,
    point_y: Vec<f64>,
    point_dydx: Vec<[f64; NX]>,
    point_dydu: Vec<[f64; NU]>,
    /// Scratch: all outputs and their Jacobians on the point's state at one interior point.
    scratch_y: Vec<f64>,
    scratch_dydx: Vec<[f64; NX]>,
    scratch_dydu: Vec<[f64; NU]>,
}

impl<M, const NX: usize, const NU: usize, const ND: usize> SqpSolver<M, NX, NU, ND>
where
    M: Model<NX, NU, ND>,
{
    /// Validates `ocp`, computes the LQR terminal cost if asked, builds the QP pattern and
    /// allocates the workspace. The initial iterate is zero; call [`Self::initialise`]. An OCP
    /// with output terms ([`OcpDefinition::outputs`]) needs [`Self::with_outputs`].
    pub fn new(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: SqpSettings,
    ) -> Result<Self, NmpcError> {
        Self::build(model, ocp, settings, None)
    }

    /// As [`Self::new`], with the model's outputs for the OCP's output cost terms and bounds
    /// (`OutputEval::new(&model)` for a model implementing [`generated::Outputs`]); checks
    /// that every term names an existing output.
    pub fn with_outputs(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: SqpSettings,
        outputs: OutputEval<M, NX, NU>,
    ) -> Result<Self, NmpcError> {
        Self::build(model, ocp, settings, Some(outputs))
    }

    fn build(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: SqpSettings,
        outputs: Option<OutputEval<M, NX, NU>>,
    ) -> Result<Self, NmpcError> {
        ocp.validate()?;
        // Without Clarabel every QP goes to the active-set path (soft bounds included): only
        // the forced Clarabel form has no solver.
        #[cfg(not(feature = "clarabel"))]
        {
            if !settings.qp.condensed_box {
                return Err(NmpcError::NeedsClarabel(
                    "QpSettings::condensed_box = false",
                ));
            }
            // The active-set methods need a positive definite condensed Hessian.
            if ocp.state_bounds.iter().any(|sb| {
                matches!(sb.softening, crate::problem::Softening::Soft { quadratic_weight, .. }
                    if quadratic_weight.is_nan() || quadratic_weight <= 0.0)
            }) {
                return Err(NmpcError::NeedsClarabel(
                    "a soft state bound without a positive quadratic weight",
                ));
            }
        }
        let pump = ocp.prediction_feedback.as_ref().and_then(|pf| pf.pump);
        let outputs = if ocp.outputs.is_empty() && pump.is_none() {
            None
        } else {
            let out = outputs.ok_or(crate::error::OcpError::OutputsUnavailable)?;
            let ny = out.len();
            let terms = ocp.outputs.costs.iter().map(|c| c.output);
            let pumped = pump.iter().flat_map(|p| [p.energy, p.phase]);
            for index in terms
                .chain(ocp.outputs.bounds.iter().map(|b| b.output))
                .chain(pumped)
            {
                if index >= ny {
                    return Err(crate::error::OcpError::OutputIndex { index, ny }.into());
                }
            }
            Some(out)
        };
        let n_out = outputs.map_or(0, |o| o.len() * (ocp.prediction_horizon + 1));
        let interior = if outputs.is_some() && !ocp.outputs.bounds.is_empty() {
            ocp.output_bound_points - 1
        } else {
            0
        };
        let ny = outputs.map_or(0, |o| o.len());
        let n_point = ny * interior * ocp.prediction_horizon;
        let n_scratch = if interior > 0 { ny } else { 0 };
        let terminal = resolve_terminal::<M, NX, NU, ND>(&model, &ocp)?;
        // Pre-stabilised predictions: the reference LQR (the gain, and P(Hp) of the recursion).
        let gains = match &ocp.prediction_feedback {
            Some(pf) => {
                let (p, k) = lqr::state_feedback(&model, &ocp, &[0.0; ND])
                    .map_err(crate::error::OcpError::from)?;
                Some(Gains::new(
                    pf.gain,
                    (&p, &k),
                    ocp.state_weight,
                    ocp.input_rate_weight,
                    ocp.input_bounds,
                    (pf.region, ocp.prediction_horizon),
                    pf.pump,
                ))
            }
            None => None,
        };
        let qp = SparseQp::new(&ocp, terminal.clone(), &settings.qp, gains);
        let (hp, hc) = (ocp.prediction_horizon, ocp.moves());
        let n_slack = qp.layout.n_slack();
        let n_var = qp.layout.n_var();
        Ok(SqpSolver {
            model,
            terminal,
            settings,
            xs: vec![[0.0; NX]; hp + 1],
            vs: vec![[0.0; NU]; hc],
            slacks: vec![0.0; n_slack],
            phi: vec![[0.0; NX]; hp],
            a: vec![[[0.0; NX]; NX]; hp],
            b: vec![[[0.0; NU]; NX]; hp],
            bd: vec![[[0.0; ND]; NX]; hp],
            track_disturbance: false,
            reference: vec![ocp.reference; hp + 1],
            u_prev: [0.0; NU],
            disturbance: [0.0; ND],
            trial_xs: vec![[0.0; NX]; hp + 1],
            trial_vs: vec![[0.0; NU]; hc],
            trial_slacks: vec![0.0; n_slack],
            stationarity: vec![0.0; n_var],
            qp,
            prepared: false,
            linearisations: 0,
            merit_weight: 0.0,
            outputs,
            out_y: vec![0.0; n_out],
            out_dydx: vec![[0.0; NX]; n_out],
            out_dydu: vec![[0.0; NU]; n_out],
            interior,
            point_y: vec![0.0; n_point],
            point_dydx: vec![[0.0; NX]; n_point],
            point_dydu: vec![[0.0; NU]; n_point],
            scratch_y: vec![0.0; n_scratch],
            scratch_dydx: vec![[0.0; NX]; n_scratch],
            scratch_dydu: vec![[0.0; NU]; n_scratch],
            ocp,
        })
    }

    /// The OCP.
    pub fn ocp(&self) -> &OcpDefinition<NX, NU> {
        &self.ocp
    }

    /// The model.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// Replaces the prediction model (e.g. by one with identified parameters). The terminal
    /// cost stays the one resolved at construction (an LQR cost-to-go is recomputed only by
    /// building a new solver: with the stage cost over the horizon, the first move hardly
    /// depends on it, and recomputing it takes a Riccati solve and a new QP pattern). The
    /// iterate is kept as the next warm start; the next call re-linearises on the new model.
    /// Allocates nothing.
    pub fn set_model(&mut self, model: M) {
        self.model = model;
        self.prepared = false;
    }

    /// The resolved terminal matrix on `[x - r; u - u_ref]` ((NX+NU)^2, row-major), if any.
    pub fn terminal_matrix(&self) -> Option<&[f64]> {
        self.terminal.as_deref()
    }

    /// QP size: (variables, constraints).
    pub fn qp_dims(&self) -> (usize, usize) {
        self.qp.dims()
    }

    /// Predicted states `x(0..=Hp)` of the current iterate.
    pub fn states(&self) -> &[[f64; NX]] {
        &self.xs
    }

    /// Free input moves `v(0..Hc)` of the current iterate.
    pub fn moves(&self) -> &[[f64; NU]] {
        &self.vs
    }

    /// Input at stage `i` (`0..Hp`) under move blocking.
    pub fn input(&self, i: usize) -> [f64; NU] {
        self.vs[self.ocp.block_of(i)]
    }

    /// The multipliers of the last QP (Clarabel's convention, `P d + q + A' z = 0`: the
    /// initial-state and continuity rows, then the inequality rows; empty if it failed).
    pub fn qp_multipliers(&self) -> &[f64] {
        self.qp.multipliers()
    }

    /// Which solver gave the last QP solution.
    pub fn qp_backend(&self) -> QpBackend {
        self.qp.backend
    }

    /// For tests: drops what the condensed active-set methods took from `H` and `A_in S` in
    /// the preparation (checks, row spans, the reduced QP's factorisation), so that the next
    /// QP computes it in the feedback, as before the preparation did it.
    #[doc(hidden)]
    pub fn forget_qp_preparation(&mut self) {
        self.qp.forget_preparation();
    }

    /// For tests: condenses the QP's Hessian by the backward recursion (`true`) or stage by
    /// stage, from the next linearisation on (by default the backward recursion from
    /// `Hp = 16` on).
    #[doc(hidden)]
    pub fn set_backward_condensing(&mut self, on: bool) {
        self.qp.set_backward_condensing(on);
    }

    /// For tests: the condensed QP's Hessian (row-major, moves and slacks), if the QP is
    /// condensed.
    #[doc(hidden)]
    pub fn condensed_hessian(&self) -> Option<&[f64]> {
        self.qp.condensed_hessian()
    }

    /// For tests: whether the last QP used the preparation's data and its factorisation of
    /// the reduced QP (see [`Self::forget_qp_preparation`]).
    #[doc(hidden)]
    pub fn qp_used_preparation(&self) -> (bool, bool) {
        self.qp.used_preparation()
    }

    /// Slacks of the soft bounds, per stage `1..=Hp` then per soft bound.
    pub fn slacks(&self) -> &[f64] {
        &self.slacks
    }

    /// The reference `r(0..=Hp)` in use.
    pub fn reference(&self) -> &[[f64; NX]] {
        &self.reference
    }

    /// Sets a reference trajectory `r(0..=Hp)`, or a constant one when `r` has length 1.
    ///
    /// A prepared QP stays prepared: the state reference enters the QP only through the
    /// gradient of the quadratic state cost, `-2 Q (r_new - r_old)` per stage (and the
    /// terminal cost's share), which is added to it, exactly. Where the reference also enters
    /// elsewhere (pre-stabilised predictions, whose policy reads it; output cost terms, which
    /// are gated by the distance to it), the next feedback linearises again instead.
    pub fn set_reference(&mut self, r: &[[f64; NX]]) -> Result<(), NmpcError> {
        let n = self.reference.len();
        if r.len() != 1 && r.len() != n {
            return Err(NmpcError::Dimension {
                what: "reference",
                expected: n,
                found: r.len(),
            });
        }
        for i in 0..n {
            let new = r[if r.len() == 1 { 0 } else { i }];
            let delta: [f64; NX] = core::array::from_fn(|k| new[k] - self.reference[i][k]);
            self.reference[i] = new;
            self.move_reference_gradient(i, &delta);
        }
        Ok(())
    }

    /// Adds `delta` to state component `k` of the reference (angle branch changes); a prepared
    /// QP stays prepared as with [`Self::set_reference`].
    pub fn shift_reference_component(&mut self, k: usize, delta: f64) {
        let d: [f64; NX] = core::array::from_fn(|c| if c == k { delta } else { 0.0 });
        for i in 0..self.reference.len() {
            self.reference[i][k] += delta;
            self.move_reference_gradient(i, &d);
        }
    }

    /// After stage `i`'s reference moved by `delta`: the prepared QP's gradient follows it, or
    /// the QP is marked for a new linearisation where the reference enters elsewhere too.
    fn move_reference_gradient(&mut self, i: usize, delta: &[f64; NX]) {
        if !self.prepared || delta.iter().all(|&v| v == 0.0) {
            return;
        }
        if !self.reference_moves_prepared_qp() {
            self.prepared = false;
            return;
        }
        self.qp.move_state_reference(i, delta);
    }

    /// Whether [`Self::set_reference`] moves a prepared QP (its gradient, exactly) rather than
    /// marking it for a new preparation: not under prediction feedback, whose inputs read the
    /// reference, nor with output cost terms, whose linearisation does.
    pub fn reference_moves_prepared_qp(&self) -> bool {
        self.ocp.prediction_feedback.is_none() && self.ocp.outputs.costs.is_empty()
    }

    /// Whether [`Self::set_disturbance`] moves a prepared QP (its defects, to first order)
    /// rather than marking it for a new preparation: not with output bounds at interior points,
    /// whose values move with the disturbance too. (The first disturbance after the solver's
    /// construction always marks it: before it the linearisation leaves `Bd` out.)
    pub fn disturbance_moves_prepared_qp(&self) -> bool {
        self.interior == 0
    }

    /// Adds `delta` to state component `k` of the whole predicted trajectory.
    pub fn shift_state_component(&mut self, k: usize, delta: f64) {
        self.xs.iter_mut().for_each(|x| x[k] += delta);
        self.prepared = false;
    }

    /// The input applied last, `u(-1)` in the cost's first move.
    pub fn set_previous_input(&mut self, u: &[f64; NU]) {
        self.u_prev = *u;
        self.prepared = false;
    }

    /// The (estimated) disturbance used in the prediction, constant over the horizon.
    ///
    /// A prepared QP stays prepared: its defects move to first order,
    /// `Phi(x(i), u(i), d) - x(i+1) ~ Phi(x(i), u(i), d_old) - x(i+1) + Bd(i) (d - d_old)`, with
    /// the `Bd(i)` of the linearisation, and `A(i)`, `B(i)` stay those at `d_old`; the next
    /// preparation linearises at `d`. A real-time iteration's one Gauss-Newton step is off the
    /// converged plan by O(|d - d_old|) either way (`runtime/tests/prepared_updates.rs`: from a
    /// converged plan, the moved QP's step is no further from SQP to convergence at `d` than
    /// the step of a QP linearised again at `d`, and 6-16x nearer in the first move than
    /// ignoring the change). A filtered disturbance estimate that changes every sample thus no
    /// longer makes every feedback linearise again. `Bd` is computed from the first call on
    /// (before it the linearisation leaves it out, and the first call marks the QP for a new
    /// linearisation); with output bounds at interior points (whose values move with `d` too)
    /// every call does.
    pub fn set_disturbance(&mut self, d: &[f64; ND]) {
        let delta: [f64; ND] = core::array::from_fn(|j| d[j] - self.disturbance[j]);
        self.disturbance = *d;
        if delta.iter().all(|&v| v == 0.0) {
            return;
        }
        if self.prepared && self.track_disturbance && self.disturbance_moves_prepared_qp() {
            for (i, bd) in self.bd.iter().enumerate() {
                let shift: [f64; NX] =
                    core::array::from_fn(|k| (0..ND).map(|j| bd[k][j] * delta[j]).sum());
                self.qp.move_defect(i, &shift);
            }
        } else {
            self.prepared = false;
        }
        self.track_disturbance = true;
    }

    /// The disturbance used in the prediction.
    pub fn disturbance(&self) -> &[f64; ND] {
        &self.disturbance
    }

    /// Sets the iterate to a forward rollout from `x0` with every move equal to `u`, slacks at
    /// the smallest value that satisfies the soft bounds.
    pub fn initialise(&mut self, x0: &[f64; NX], u: &[f64; NU]) {
        self.xs[0] = *x0;
        self.vs.iter_mut().for_each(|v| *v = *u);
        for i in 0..self.ocp.prediction_horizon {
            self.xs[i + 1] = rk4(
                &self.model,
                &self.xs[i],
                u,
                &self.disturbance,
                self.ocp.ts,
                self.ocp.substeps,
            );
        }
        self.reset_slacks();
        self.prepared = false;
    }

    fn reset_slacks(&mut self) {
        for i in 1..=self.ocp.prediction_horizon {
            self.reset_stage_slacks(i);
        }
    }

    /// The slacks of stage `i` at the smallest values that satisfy its soft bounds (state
    /// bounds, then output bounds).
    fn reset_stage_slacks(&mut self, i: usize) {
        let n_soft = self.qp.layout.n_soft;
        let mut bi = 0;
        for sb in &self.ocp.state_bounds {
            if let Softening::Soft { .. } = sb.softening {
                let x = self.xs[i][sb.index];
                self.slacks[(i - 1) * n_soft + bi] = (x - sb.upper).max(sb.lower - x).max(0.0);
                bi += 1;
            }
        }
        if let Some(out) = &self.outputs {
            let u = self.vs[self.ocp.block_of(i)];
            for ob in &self.ocp.outputs.bounds {
                if let Softening::Soft { .. } = ob.softening {
                    let y = out.value(&self.model, &self.xs[i], &u, ob.output);
                    let mut s = (y - ob.upper).max(ob.lower - y).max(0.0);
                    // The slack of stage i also covers interval i's interior points (stage 1's
                    // interval 0's as well).
                    let intervals = if i == 1 { 0..2 } else { i..i + 1 };
                    for iv in intervals.filter(|&iv| iv < self.ocp.prediction_horizon) {
                        let u = self.vs[self.ocp.block_of(iv)];
                        self.for_interior_points(&self.xs[iv], &u, |_, pt| {
                            let y = out.value(&self.model, &pt.x_next, &u, ob.output);
                            s = s.max(y - ob.upper).max(ob.lower - y);
                        });
                    }
                    self.slacks[(i - 1) * n_soft + bi] = if s.is_finite() { s } else { 0.0 };
                    bi += 1;
                }
            }
        }
    }

    /// Calls `f(p, point)` at each interior point `p = 1..=interior` of the interval from `x`
    /// with input `u` where the output bounds are imposed (none with one point per interval).
    fn for_interior_points(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
        f: impl FnMut(usize, &StateInputSensitivities<NX, NU>),
    ) {
        if self.interior > 0 {
            rk4_with_state_input_sensitivities_at_points(
                &self.model,
                x,
                u,
                &self.disturbance,
                self.ocp.ts,
                self.ocp.substeps,
                self.interior + 1,
                f,
            );
        }
    }

    /// The slack of output bound `ob` (`b` among the bounds) at stage `i`, 0 for a hard one.
    fn output_slack(&self, b: usize, ob: &OutputBound, i: usize, slacks: &[f64]) -> f64 {
        if ob.softening == Softening::Hard {
            return 0.0;
        }
        let soft_states = self
            .ocp
            .state_bounds
            .iter()
            .filter(|sb| sb.softening != Softening::Hard)
            .count();
        let soft_before = self.ocp.outputs.bounds[..b]
            .iter()
            .filter(|o| o.softening != Softening::Hard)
            .count();
        slacks[(i - 1) * self.qp.layout.n_soft + soft_states + soft_before]
    }

    /// Sets the iterate from a trajectory: `states[i]` for stages `0..=Hp` and `input(i)` for the
    /// moves (stage `j` for move `j`), e.g. the first stages of a longer plan. Missing stages
    /// are filled by a rollout with the last input.
    pub fn set_iterate(&mut self, states: &[[f64; NX]], input: impl Fn(usize) -> [f64; NU]) {
        let hp = self.ocp.prediction_horizon;
        for j in 0..self.vs.len() {
            self.vs[j] = input(j);
        }
        for i in 0..=hp {
            if i < states.len() {
                self.xs[i] = states[i];
            } else {
                let u = self.input(i - 1);
                self.xs[i] = rk4(
                    &self.model,
                    &self.xs[i - 1],
                    &u,
                    &self.disturbance,
                    self.ocp.ts,
                    self.ocp.substeps,
                );
            }
        }
        self.reset_slacks();
        self.prepared = false;
    }

    /// Warm start for the next sample: drops stage 0, appends a rollout of the last stage with
    /// the last move, and shifts the moves: move `j` becomes the old plan's input one sample
    /// after block `j` starts (for a scalar `Hc`, move `j + 1`; the last one is repeated).
    pub fn shift(&mut self) {
        let hp = self.ocp.prediction_horizon;
        self.xs.copy_within(1.., 0);
        let last_u = self.input(hp - 1);
        self.xs[hp] = rk4(
            &self.model,
            &self.xs[hp - 1],
            &last_u,
            &self.disturbance,
            self.ocp.ts,
            self.ocp.substeps,
        );
        for j in 0..self.vs.len() {
            // The old move read is at index >= j, not yet overwritten.
            let from = self.ocp.block_of((self.ocp.block_start(j) + 1).min(hp - 1));
            self.vs[j] = self.vs[from];
        }
        let n_soft = self.qp.layout.n_soft;
        if n_soft > 0 {
            self.slacks.copy_within(n_soft.., 0);
            self.reset_last_slacks();
        }
        self.prepared = false;
    }

    fn reset_last_slacks(&mut self) {
        self.reset_stage_slacks(self.ocp.prediction_horizon);
    }

    /// Whether every entry of the iterate is finite.
    pub fn iterate_is_finite(&self) -> bool {
        self.xs
            .iter()
            .flatten()
            .chain(self.vs.iter().flatten())
            .chain(&self.slacks)
            .all(|v| v.is_finite())
    }

    /// Pre-stabilised predictions with the reference LQR gain: puts the iterate's inputs on
    /// the policy `u(i) = w(c(i)) + policy(x(i), r(i))`, each block's offset `w` read at the
    /// block's first stage (after a shift, the old plan's, as the moves of `Hc` move blocks
    /// shift). Without it the stages' inputs would be free between solves.
    fn project_on_policy(&mut self) {
        let Some(pf) = &self.ocp.prediction_feedback else {
            return;
        };
        let hp = self.ocp.prediction_horizon;
        let mut w = [0.0; NU];
        let mut next_start = 0;
        for i in 0..hp {
            // The pump's energy and phase at the planned state (outputs of the state alone).
            let pumped = match (pf.pump, self.outputs) {
                (Some(p), Some(out)) => {
                    let value = |k| out.value(&self.model, &self.xs[i], &[0.0; NU], k);
                    Some((value(p.energy), value(p.phase)))
                }
                _ => None,
            };
            let Some(fb) = self
                .qp
                .feedback_policy(&self.xs[i], &self.reference[i], pumped)
            else {
                return;
            };
            if i == next_start {
                w = core::array::from_fn(|m| self.vs[i][m] - fb[m]);
                next_start += match &pf.offsets {
                    ControlHorizon::Moves(m) if i + 1 < *m => 1,
                    ControlHorizon::Moves(m) => hp + 1 - m,
                    ControlHorizon::Blocks(b) => {
                        let mut s = 0;
                        b.iter()
                            .find(|&&l| {
                                s += l;
                                s > i
                            })
                            .copied()
                            .unwrap_or(hp)
                    }
                };
            }
            self.vs[i] = core::array::from_fn(|m| w[m] + fb[m]);
        }
    }

    /// Linearises at the iterate (RK4 with sensitivities on every interval) and writes the QP.
    fn linearise(&mut self) {
        self.linearisations = self.linearisations.wrapping_add(1);
        self.project_on_policy();
        let interior = self.interior;
        for i in 0..self.ocp.prediction_horizon {
            let u = self.vs[self.ocp.block_of(i)];
            let lin = match self.outputs {
                Some(out) if interior > 0 => {
                    // The outputs at the interval's interior points, their Jacobians on
                    // (x(i), u(i)) by the chain rule through the point's sensitivities.
                    let (model, ny) = (&self.model, out.len());
                    let (sy, sdx, sdu) = (
                        &mut self.scratch_y,
                        &mut self.scratch_dydx,
                        &mut self.scratch_dydu,
                    );
                    let (py, pdx, pdu) = (
                        &mut self.point_y,
                        &mut self.point_dydx,
                        &mut self.point_dydu,
                    );
                    rk4_with_state_input_sensitivities_at_points(
                        model,
                        &self.xs[i],
                        &u,
                        &self.disturbance,
                        self.ocp.ts,
                        self.ocp.substeps,
                        interior + 1,
                        |p, pt| {
                            out.jacobians(model, &pt.x_next, &u, sy, sdx, sdu);
                            let f = (i * interior + p - 1) * ny;
                            for k in 0..ny {
                                py[f + k] = sy[k];
                                pdx[f + k] = core::array::from_fn(|c| {
                                    (0..NX).map(|l| sdx[k][l] * pt.a[l][c]).sum()
                                });
                                pdu[f + k] = core::array::from_fn(|m| {
                                    sdu[k][m] + (0..NX).map(|l| sdx[k][l] * pt.b[l][m]).sum::<f64>()
                                });
                            }
                        },
                    )
                }
                _ if self.track_disturbance => {
                    // The same x+, A and B bit for bit, with Bd for `set_disturbance`.
                    let lin = rk4_with_sensitivities(
                        &self.model,
                        &self.xs[i],
                        &u,
                        &self.disturbance,
                        self.ocp.ts,
                        self.ocp.substeps,
                    );
                    self.bd[i] = lin.bd;
                    StateInputSensitivities {
                        x_next: lin.x_next,
                        a: lin.a,
                        b: lin.b,
                    }
                }
                _ => rk4_with_state_input_sensitivities(
                    &self.model,
                    &self.xs[i],
                    &u,
                    &self.disturbance,
                    self.ocp.ts,
                    self.ocp.substeps,
                ),
            };
            self.phi[i] = lin.x_next;
            self.a[i] = lin.a;
            self.b[i] = lin.b;
        }
        let outputs = self.outputs.map(|out| {
            let ny = out.len();
            for i in 0..=self.ocp.prediction_horizon {
                let u = self.vs[self.ocp.block_of(i)];
                let f = i * ny;
                out.jacobians(
                    &self.model,
                    &self.xs[i],
                    &u,
                    &mut self.out_y[f..f + ny],
                    &mut self.out_dydx[f..f + ny],
                    &mut self.out_dydu[f..f + ny],
                );
            }
            ny
        });
        self.qp.linearise(&QpData {
            xs: &self.xs,
            vs: &self.vs,
            slacks: &self.slacks,
            phi: &self.phi,
            a: &self.a,
            b: &self.b,
            reference: &self.reference,
            u_prev: &self.u_prev,
            outputs: outputs.map(|ny| OutputData {
                ny,
                y: &self.out_y,
                dydx: &self.out_dydx,
                dydu: &self.out_dydu,
                interior,
                point_y: &self.point_y,
                point_dydx: &self.point_dydx,
                point_dydu: &self.point_dydu,
            }),
        });
    }

    /// RTI preparation: everything that does not need the new measurement (linearisation and
    /// QP assembly at the current, usually shifted, iterate).
    pub fn prepare(&mut self) {
        self.linearise();
        self.prepared = true;
    }

    /// Whether [`Self::prepare`] has run since the last change.
    pub fn is_prepared(&self) -> bool {
        self.prepared
    }

    /// Linearisations of the whole horizon since construction: one per [`Self::prepare`]
    /// (also the one a [`Self::feedback`] makes when the QP is not prepared) and one per SQP
    /// iteration. A real-time iteration that keeps its preparation makes one per step.
    pub fn linearisations(&self) -> u64 {
        self.linearisations
    }

    /// Solves the prepared QP for `x_hat` without changing the iterate (diagnostics and
    /// benchmarks: the QP alone). Prepares first if needed.
    pub fn solve_qp(&mut self, x_hat: &[f64; NX]) -> QpStatus {
        if !self.prepared {
            self.prepare();
        }
        self.qp.set_initial_state(x_hat, &self.xs[0]);
        self.qp.solve()
    }

    /// RTI feedback: sets `dx(0) = x_hat - x(0)`, solves the prepared QP and takes the full
    /// step. Prepares first if needed. On failure the iterate is unchanged.
    pub fn feedback(&mut self, x_hat: &[f64; NX]) -> SqpReport {
        if !self.prepared {
            self.prepare();
        }
        self.prepared = false;
        self.qp.set_initial_state(x_hat, &self.xs[0]);
        let status = self.qp.solve();
        let qp_iterations = self.qp.iterations;
        if !status.is_usable() {
            return SqpReport {
                status: SqpStatus::QpFailed(status),
                sqp_iterations: 1,
                qp_iterations,
                kkt_residual: f64::INFINITY,
                cost: self.cost_of_iterate(),
            };
        }
        let kkt = self.qp.kkt_residual(&mut self.stationarity);
        if !kkt.is_finite() {
            return SqpReport {
                status: SqpStatus::NonFinite,
                sqp_iterations: 1,
                qp_iterations,
                kkt_residual: kkt,
                cost: self.cost_of_iterate(),
            };
        }
        self.apply_step(1.0);
        SqpReport {
            status: SqpStatus::RtiStep,
            sqp_iterations: 1,
            qp_iterations,
            kkt_residual: kkt,
            cost: self.cost_of_iterate(),
        }
    }

    /// SQP to convergence from the current iterate, for the measured `x_hat` (which becomes
    /// `x(0)`): linearise, solve the QP, stop on a KKT residual below tolerance, otherwise take
    /// a step chosen by backtracking on the L1 merit function `J + mu (||c||_1 + bound
    /// violation)`.
    pub fn solve(&mut self, x_hat: &[f64; NX]) -> SqpReport {
        self.xs[0] = *x_hat;
        self.merit_weight = 0.0;
        let mut qp_iterations = 0;
        let mut kkt = f64::INFINITY;
        let mut iterations = 0;
        loop {
            self.linearise();
            self.prepared = false;
            let status = self.qp.solve();
            iterations += 1;
            qp_iterations += self.qp.iterations;
            let report = |status, kkt, cost| SqpReport {
                status,
                sqp_iterations: iterations,
                qp_iterations,
                kkt_residual: kkt,
                cost,
            };
            if !status.is_usable() {
                return report(SqpStatus::QpFailed(status), kkt, self.cost_of_iterate());
            }
            kkt = self.qp.kkt_residual(&mut self.stationarity);
            let step_norm = self.qp.step().iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if !kkt.is_finite() || !step_norm.is_finite() {
                return report(SqpStatus::NonFinite, kkt, self.cost_of_iterate());
            }
            if kkt <= self.settings.kkt_tolerance {
                return report(SqpStatus::Converged, kkt, self.cost_of_iterate());
            }
            if step_norm <= self.settings.min_step_norm {
                return report(SqpStatus::SmallStep, kkt, self.cost_of_iterate());
            }
            let alpha = if self.settings.line_search {
                self.line_search()
            } else {
                1.0
            };
            self.apply_step(alpha);
            if iterations >= self.settings.max_iterations {
                return report(SqpStatus::MaxIterations, kkt, self.cost_of_iterate());
            }
        }
    }

    /// Backtracking on `phi(w) = J(w) + mu * infeasibility(w)`; returns the step fraction.
    fn line_search(&mut self) -> f64 {
        let z_max = self
            .qp
            .multipliers()
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        self.merit_weight = self.merit_weight.max(1.1 * z_max + 1e-6);
        let mu = self.merit_weight;
        // Current merit from the linearisation (phi(i) is Phi at the iterate).
        let infeas0 = self.infeasibility_linearised();
        let phi0 = self.cost_of_iterate() + mu * infeas0;
        let grad_dot_step: f64 = self
            .qp
            .q
            .iter()
            .zip(self.qp.step())
            .map(|(g, d)| g * d)
            .sum();
        let slope = grad_dot_step - mu * infeas0;
        let mut alpha = 1.0;
        loop {
            self.fill_trial(alpha);
            let phi = self.trial_merit(mu);
            if phi <= phi0 + self.settings.armijo * alpha * slope.min(0.0)
                || alpha <= self.settings.min_step_fraction
            {
                return alpha;
            }
            alpha *= 0.5;
        }
    }

    fn fill_trial(&mut self, alpha: f64) {
        let l = self.qp.layout;
        let d = self.qp.step();
        for (i, x) in self.trial_xs.iter_mut().enumerate() {
            for (k, xk) in x.iter_mut().enumerate() {
                *xk = self.xs[i][k] + alpha * d[l.x(i) + k];
            }
        }
        for (j, v) in self.trial_vs.iter_mut().enumerate() {
            for (m, vm) in v.iter_mut().enumerate() {
                *vm = self.vs[j][m] + alpha * d[l.v(j) + m];
            }
        }
        for (s, sv) in self.trial_slacks.iter_mut().enumerate() {
            *sv = (self.slacks[s] + alpha * d[l.s(s)]).max(0.0);
        }
    }

    fn apply_step(&mut self, alpha: f64) {
        self.fill_trial(alpha);
        core::mem::swap(&mut self.xs, &mut self.trial_xs);
        core::mem::swap(&mut self.vs, &mut self.trial_vs);
        core::mem::swap(&mut self.slacks, &mut self.trial_slacks);
    }

    /// L1 infeasibility at the iterate using the stored linearisation: QP `b` holds the
    /// defects (equality rows) and the bound margins (inequality rows, negative when violated).
    fn infeasibility_linearised(&self) -> f64 {
        let (n_var, m) = self.qp.dims();
        let _ = n_var;
        let n_eq = NX * (self.ocp.prediction_horizon + 1);
        let mut sum = 0.0;
        for r in NX..n_eq {
            sum += self.qp.b[r].abs();
        }
        for r in n_eq..m {
            sum += (-self.qp.b[r]).max(0.0);
        }
        sum
    }

    fn trial_merit(&self, mu: f64) -> f64 {
        let (xs, vs, slacks) = (&self.trial_xs, &self.trial_vs, &self.trial_slacks);
        let mut infeas = 0.0;
        for i in 0..self.ocp.prediction_horizon {
            let u = vs[self.ocp.block_of(i)];
            let next = rk4(
                &self.model,
                &xs[i],
                &u,
                &self.disturbance,
                self.ocp.ts,
                self.ocp.substeps,
            );
            for k in 0..NX {
                infeas += (next[k] - xs[i + 1][k]).abs();
            }
        }
        infeas += self.bound_violation(xs, vs, slacks);
        self.cost(xs, vs, slacks) + mu * infeas
    }

    fn bound_violation(&self, xs: &[[f64; NX]], vs: &[[f64; NU]], slacks: &[f64]) -> f64 {
        let mut v = 0.0;
        if let Some(b) = &self.ocp.input_bounds {
            for u in vs {
                for m in 0..NU {
                    v += (u[m] - b.upper[m]).max(0.0) + (b.lower[m] - u[m]).max(0.0);
                }
            }
        }
        if let Some(b) = &self.ocp.input_rate_bounds {
            for j in 0..vs.len() {
                let prev = if j == 0 { self.u_prev } else { vs[j - 1] };
                for m in 0..NU {
                    let du = vs[j][m] - prev[m];
                    v += (du - b.upper[m]).max(0.0) + (b.lower[m] - du).max(0.0);
                }
            }
        }
        let n_soft = self.qp.layout.n_soft;
        if let Some(out) = &self.outputs {
            // Hard output bounds at stage 0 (see `OutputBound`).
            for ob in &self.ocp.outputs.bounds {
                if ob.softening == Softening::Hard {
                    let y = out.value(&self.model, &xs[0], &vs[0], ob.output);
                    v += (y - ob.upper).max(0.0) + (ob.lower - y).max(0.0);
                }
            }
        }
        for i in 1..xs.len() {
            let mut bi = 0;
            for sb in &self.ocp.state_bounds {
                let s = match sb.softening {
                    Softening::Hard => 0.0,
                    Softening::Soft { .. } => {
                        bi += 1;
                        slacks[(i - 1) * n_soft + bi - 1]
                    }
                };
                let x = xs[i][sb.index];
                v += (x - sb.upper - s).max(0.0) + (sb.lower - x - s).max(0.0);
            }
            if let Some(out) = &self.outputs {
                let u = vs[self.ocp.block_of(i)];
                for ob in &self.ocp.outputs.bounds {
                    let s = match ob.softening {
                        Softening::Hard => 0.0,
                        Softening::Soft { .. } => {
                            bi += 1;
                            slacks[(i - 1) * n_soft + bi - 1]
                        }
                    };
                    let y = out.value(&self.model, &xs[i], &u, ob.output);
                    v += (y - ob.upper - s).max(0.0) + (ob.lower - y - s).max(0.0);
                }
            }
        }
        // The output bounds at the intervals' interior points, soft ones with the slack of
        // stage max(i, 1).
        if let (Some(out), true) = (&self.outputs, self.interior > 0) {
            for i in 0..xs.len() - 1 {
                let u = vs[self.ocp.block_of(i)];
                self.for_interior_points(&xs[i], &u, |_, pt| {
                    for (b, ob) in self.ocp.outputs.bounds.iter().enumerate() {
                        let s = self.output_slack(b, ob, i.max(1), slacks);
                        let y = out.value(&self.model, &pt.x_next, &u, ob.output);
                        v += (y - ob.upper - s).max(0.0) + (ob.lower - y - s).max(0.0);
                    }
                });
            }
        }
        v
    }

    /// `J` of the current iterate.
    pub fn cost_of_iterate(&self) -> f64 {
        self.cost(&self.xs, &self.vs, &self.slacks)
    }

    /// `J(x, v, s)`: stage costs, terminal cost, input-move costs and slack penalties.
    fn cost(&self, xs: &[[f64; NX]], vs: &[[f64; NU]], slacks: &[f64]) -> f64 {
        let (hp, hc) = (self.ocp.prediction_horizon, self.ocp.moves());
        let q = &self.ocp.state_weight;
        let mut j = 0.0;
        for i in 1..=hp {
            if i == hp && self.terminal.is_some() {
                continue;
            }
            let e: [f64; NX] = core::array::from_fn(|k| xs[i][k] - self.reference[i][k]);
            for r in 0..NX {
                for c in 0..NX {
                    j += e[r] * q[r][c] * e[c];
                }
            }
        }
        if let Some(t) = &self.terminal {
            let nz = NX + NU;
            let z = |k: usize| {
                if k < NX {
                    xs[hp][k] - self.reference[hp][k]
                } else {
                    vs[hc - 1][k - NX] - self.ocp.input_reference[k - NX]
                }
            };
            for r in 0..nz {
                for c in 0..nz {
                    j += z(r) * t[r * nz + c] * z(c);
                }
            }
        }
        let rw = &self.ocp.input_rate_weight;
        for jj in 0..hc {
            let prev = if jj == 0 { self.u_prev } else { vs[jj - 1] };
            let du: [f64; NU] = core::array::from_fn(|m| vs[jj][m] - prev[m]);
            for r in 0..NU {
                for c in 0..NU {
                    j += du[r] * rw[r][c] * du[c];
                }
            }
        }
        if let Some(out) = &self.outputs {
            for i in 1..=hp {
                let u = vs[self.ocp.block_of(i)];
                if self.qp.output_cost_off(&xs[i], &self.reference[i]) {
                    continue;
                }
                for c in &self.ocp.outputs.costs {
                    if c.stages.contains(i, hp) {
                        let r = out.value(&self.model, &xs[i], &u, c.output) - c.reference;
                        j += c.weight * r * r;
                    }
                }
            }
        }
        let n_soft = self.qp.layout.n_soft;
        if n_soft > 0 {
            let mut bi = 0;
            let softenings = self.ocp.state_bounds.iter().map(|sb| sb.softening);
            let output_softenings = self.ocp.outputs.bounds.iter().map(|ob| ob.softening);
            for softening in softenings.chain(output_softenings) {
                if let Softening::Soft {
                    linear_weight,
                    quadratic_weight,
                } = softening
                {
                    for i in 0..hp {
                        let s = slacks[i * n_soft + bi];
                        j += linear_weight * s + quadratic_weight * s * s;
                    }
                    bi += 1;
                }
            }
        }
        j
    }
}

/// The terminal matrix the OCP asks for on `model` ((NX+NU)^2, row-major), if any: the LQR
/// cost-to-go at the reference times a factor, with the stage weight added where asked.
fn resolve_terminal<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    ocp: &OcpDefinition<NX, NU>,
) -> Result<Option<Vec<f64>>, crate::error::OcpError>
where
    M: Model<NX, NU, ND>,
{
    let cost_to_go = |factor: f64| -> Result<Vec<f64>, crate::error::OcpError> {
        Ok(lqr::terminal_cost_to_go(model, ocp, &[0.0; ND])?
            .into_iter()
            .map(|v| factor * v)
            .collect())
    };
    Ok(match &ocp.terminal_cost {
        TerminalCost::None => None,
        TerminalCost::Matrix(m) => Some(m.clone()),
        TerminalCost::Lqr => Some(cost_to_go(1.0)?),
        TerminalCost::ScaledLqr(factor) => Some(cost_to_go(*factor)?),
        TerminalCost::LqrPlusStage(factor) => {
            let mut m = cost_to_go(*factor)?;
            let nz = NX + NU;
            for r in 0..NX {
                for c in 0..NX {
                    m[r * nz + c] += ocp.state_weight[r][c];
                }
            }
            Some(m)
        }
    })
}
