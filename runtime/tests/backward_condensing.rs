//! The condensed Hessian by the backward recursion (`M(j) = Q(j) + A(j)' M(j+1) A(j)`, one
//! `NX`-term product per entry, the default from `Hp = 16` on) against the stage-by-stage sum
//! `sum_i G(i)' Q(i) G(i)` it replaces, which is the definition: at perturbed linearisation
//! points (continuity defects, several horizons, move blocking with blocks of one and of many
//! stages, the terminal cost, a soft state bound's slacks, the cart-pole and the Furuta
//! pendulum) both give the same `H` up to round-off.

mod common;

use common::{cartpole_ocp, Rng};
use generated::cartpole::Nominal as Cartpole;
use generated::furuta_simplified::Nominal as Furuta;
use generated::Model;
use runtime::{OcpDefinition, SqpSettings, SqpSolver};

/// The largest entrywise difference between the two Hessians, relative to the largest
/// entry, and whether they differ at all (bit for bit).
fn compare<M: Model<4, 1, 1> + Copy>(
    model: M,
    def: &OcpDefinition<4, 1>,
    rng: &mut Rng,
    spread: [f64; 4],
) -> (f64, bool) {
    let mut settings = SqpSettings::default();
    // Keep the condensed QP at every horizon (else long horizons go to the Riccati path).
    settings.qp.riccati_min_horizon = usize::MAX;
    let hp = def.prediction_horizon;
    let x0: [f64; 4] = core::array::from_fn(|k| rng.uniform(-spread[k], spread[k]));
    let mut states = Vec::new();
    let mut x = x0;
    for _ in 0..=hp {
        states.push(x);
        x = core::array::from_fn(|k| x[k] + rng.uniform(-0.1, 0.1) * spread[k]);
    }
    let moves: Vec<f64> = (0..hp).map(|_| rng.uniform(-0.2, 0.2)).collect();
    let mut hs = Vec::new();
    for backward in [true, false] {
        let mut s = SqpSolver::new(model, def.clone(), settings).unwrap();
        s.set_backward_condensing(backward);
        s.initialise(&x0, &[0.0]);
        s.set_iterate(&states, |j| [moves[j]]);
        s.prepare();
        hs.push(s.condensed_hessian().expect("a condensed QP").to_vec());
    }
    let (a, b) = (&hs[0], &hs[1]);
    assert_eq!(a.len(), b.len());
    let n = (a.len() as f64).sqrt() as usize;
    assert_eq!(n * n, a.len());
    let scale = b.iter().fold(0.0f64, |m, t| m.max(t.abs()));
    assert!(scale > 0.0 && scale.is_finite(), "H = {b:?}");
    let mut worst = 0.0f64;
    for r in 0..n {
        for c in 0..n {
            assert!(a[r * n + c].is_finite(), "H[{r}][{c}] = {}", a[r * n + c]);
            assert_eq!(
                a[r * n + c],
                a[c * n + r],
                "backward H not symmetric at {r},{c}"
            );
            worst = worst.max((a[r * n + c] - b[r * n + c]).abs() / scale);
        }
    }
    (worst, a != b)
}

#[test]
fn the_backward_recursion_gives_the_stage_by_stage_hessian() {
    let mut rng = Rng(0xBAC4);
    let furuta = [1.0, 3.0, 3.2, 5.0];
    let mut differed = 0;
    let mut cases = 0;
    for hp in [1, 2, 5, 10, 16, 25, 40] {
        for hc in [hp, 3, 2, 1] {
            if hc > hp {
                continue;
            }
            let def = OcpDefinition {
                prediction_horizon: hp,
                control_horizon: hc.into(),
                ..OcpDefinition::furuta_default()
            };
            let (worst, differs) = compare(Furuta, &def, &mut rng, furuta);
            // Over 2 s the unstable pendulum's sensitivities grow by about 1e8, and H's entries
            // with them: the round-off of either sum is relative to the largest.
            assert!(worst < 1e-12, "Furuta Hp {hp} Hc {hc}: {worst:e}");
            differed += differs as usize;
            cases += 1;
        }
    }
    for hp in [10, 40] {
        // (Positive quadratic weights: without one the condensed Hessian is only semidefinite
        // and the QP is Clarabel's, which `--no-default-features` leaves out.)
        for soft in [(1e3, 1.0), (1e2, 10.0)] {
            let def = cartpole_ocp(hp, 0.45, soft);
            let (worst, differs) = compare(Cartpole, &def, &mut rng, [0.4, 1.0, 3.2, 4.0]);
            assert!(worst < 1e-12, "cart-pole Hp {hp} {soft:?}: {worst:e}");
            differed += differs as usize;
            cases += 1;
        }
    }
    // The two are different sums (else this compared one path with itself).
    assert!(differed * 2 > cases, "{differed} of {cases} differ at all");
}
