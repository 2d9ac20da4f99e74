//! One evaluation interface over the built-in generated models and over any spec evaluated at
//! run time by the expression-graph interpreter (`furuta eval`).

use generated::{cartpole, furuta_full, furuta_simplified};
use model_spec::eval::Evaluator;
use model_spec::graph::ExprId;
use model_spec::Model;

/// Everything `furuta eval` prints for one point.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// `xdot`.
    pub xdot: Vec<f64>,
    /// `d xdot / d x`, row-major.
    pub dfdx: Vec<Vec<f64>>,
    /// `d xdot / d u`, `NX x NU`.
    pub dfdu: Vec<Vec<f64>>,
    /// `d xdot / d d`, `NX x ND`.
    pub dfdd: Vec<Vec<f64>>,
    /// The mass matrix at `q`.
    pub mass: Vec<Vec<f64>>,
    /// Total energy.
    pub energy: f64,
    /// The outputs `y(x, u)` (the energy first, then the spec's `[outputs]`).
    pub y: Vec<f64>,
    /// `d y / d x`, `NY x NX`.
    pub dydx: Vec<Vec<f64>>,
    /// `d y / d u`, `NY x NU`.
    pub dydu: Vec<Vec<f64>>,
}

/// Dimensions of a model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Coordinates.
    pub nq: usize,
    /// Inputs.
    pub nu: usize,
    /// Disturbances.
    pub nd: usize,
}

impl Dims {
    /// States.
    pub fn nx(&self) -> usize {
        2 * self.nq
    }
}

/// A model that can be evaluated at a point.
pub enum Evaluable {
    /// A built-in generated model (folded parameters).
    Builtin(Builtin),
    /// A spec evaluated by the interpreter.
    Spec(Box<SpecEvaluator>),
}

/// The built-in generated models.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Builtin {
    /// `generated::furuta_full`
    FurutaFull,
    /// `generated::furuta_simplified`
    FurutaSimplified,
    /// `generated::cartpole`
    Cartpole,
}

impl Builtin {
    /// By command-line name.
    pub fn from_name(name: &str) -> Option<Builtin> {
        match name {
            "full" | "furuta_full" => Some(Builtin::FurutaFull),
            "simplified" | "furuta_simplified" => Some(Builtin::FurutaSimplified),
            "cartpole" => Some(Builtin::Cartpole),
            _ => None,
        }
    }
}

fn rows<const R: usize, const C: usize>(m: &[[f64; C]; R]) -> Vec<Vec<f64>> {
    m.iter().map(|r| r.to_vec()).collect()
}

macro_rules! eval_builtin {
    ($m:ident, $x:expr, $u:expr, $d:expr) => {{
        let x: [f64; $m::NX] = $x.try_into().ok()?;
        let u: [f64; $m::NU] = $u.try_into().ok()?;
        let d: [f64; $m::ND] = $d.try_into().ok()?;
        let j = $m::dynamics_jacobians(&x, &u, &d);
        let mut q = [0.0; $m::NQ];
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = x[2 * i];
        }
        let y = $m::outputs_jacobians(&x, &u);
        Some(Evaluation {
            xdot: j.xdot.to_vec(),
            dfdx: rows(&j.dfdx),
            dfdu: rows(&j.dfdu),
            dfdd: rows(&j.dfdd),
            mass: rows(&$m::mass_matrix(&q)),
            energy: $m::energy(&x),
            y: y.y.to_vec(),
            dydx: rows(&y.dydx),
            dydu: rows(&y.dydu),
        })
    }};
}

/// A spec compiled at run time and evaluated by the graph interpreter.
pub struct SpecEvaluator {
    model: Model,
    plan: Evaluator,
    dims: Dims,
}

impl SpecEvaluator {
    /// Plans the evaluation of a derived model (folded parameters).
    pub fn new(model: Model) -> Self {
        let f = &model.folded;
        let mut roots: Vec<ExprId> = f.jacobian_outputs();
        roots.extend(f.mass.iter().flatten().copied());
        roots.push(f.energy);
        roots.extend(f.output_jacobian_outputs());
        let plan = Evaluator::new(&model.graph, &roots);
        let dims = Dims {
            nq: model.spec.coordinates.len(),
            nu: f.inputs.len(),
            nd: f.disturbances.len(),
        };
        SpecEvaluator { model, plan, dims }
    }

    fn eval(&self, x: &[f64], u: &[f64], d: &[f64]) -> Option<Evaluation> {
        let Dims { nq, nu, nd } = self.dims;
        let nx = 2 * nq;
        if x.len() != nx || u.len() != nu || d.len() != nd {
            return None;
        }
        let f = &self.model.folded;
        let mut env = vec![0.0; self.model.graph.symbol_count()];
        for (s, v) in f
            .state
            .iter()
            .zip(x)
            .chain(f.inputs.iter().zip(u))
            .chain(f.disturbances.iter().zip(d))
        {
            env[s.index()] = *v;
        }
        let v = self.plan.run(&self.model.graph, &env);
        let mut it = v.into_iter();
        let mut take = |r: usize, c: usize| -> Vec<Vec<f64>> {
            (0..r)
                .map(|_| (0..c).map(|_| it.next().unwrap_or(f64::NAN)).collect())
                .collect()
        };
        let xdot = take(1, nx).remove(0);
        let dfdx = take(nx, nx);
        let dfdu = take(nx, nu);
        let dfdd = take(nx, nd);
        let mass = take(nq, nq);
        let energy = take(1, 1)[0][0];
        let ny = f.outputs.len();
        let y = take(1, ny).remove(0);
        let dydx = take(ny, nx);
        let dydu = take(ny, nu);
        Some(Evaluation {
            xdot,
            dfdx,
            dfdu,
            dfdd,
            mass,
            energy,
            y,
            dydx,
            dydu,
        })
    }
}

impl Evaluable {
    /// The model's dimensions.
    pub fn dims(&self) -> Dims {
        match self {
            Evaluable::Builtin(Builtin::FurutaFull) => Dims {
                nq: furuta_full::NQ,
                nu: furuta_full::NU,
                nd: furuta_full::ND,
            },
            Evaluable::Builtin(Builtin::FurutaSimplified) => Dims {
                nq: furuta_simplified::NQ,
                nu: furuta_simplified::NU,
                nd: furuta_simplified::ND,
            },
            Evaluable::Builtin(Builtin::Cartpole) => Dims {
                nq: cartpole::NQ,
                nu: cartpole::NU,
                nd: cartpole::ND,
            },
            Evaluable::Spec(s) => s.dims,
        }
    }

    /// Evaluates at `(x, u, d)`; `None` when a length does not match [`Evaluable::dims`].
    pub fn eval(&self, x: &[f64], u: &[f64], d: &[f64]) -> Option<Evaluation> {
        match self {
            Evaluable::Builtin(Builtin::FurutaFull) => eval_builtin!(furuta_full, x, u, d),
            Evaluable::Builtin(Builtin::FurutaSimplified) => {
                eval_builtin!(furuta_simplified, x, u, d)
            }
            Evaluable::Builtin(Builtin::Cartpole) => eval_builtin!(cartpole, x, u, d),
            Evaluable::Spec(s) => s.eval(x, u, d),
        }
    }
}
