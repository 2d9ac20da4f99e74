//! Runs `N` closed-loop steps of the default controller after a 40-step warm-up, for counting
//! heap allocations with an external tool, e.g.
//! `valgrind --tool=dhat target/release/examples/alloc_probe 0` vs `... 200`: the difference in
//! total blocks, divided by 200, is the allocations per control step. A second argument
//! `feedback` runs the seed's Hc = 2 with pre-stabilised predictions and the energy term of
//! `scenarios/variants/6.4-hc2-feedback.toml` instead (from 0.64 rad off the upright); a number sets
//! `Hp = Hc` of the default (e.g. 40: the Riccati QP path, `QpSettings::riccati_min_horizon`).
use generated::furuta_simplified::Nominal;
use runtime::{
    rk4, ControlHorizon, ControllerSettings, FeedbackGain, NmpcController, OcpDefinition,
    OutputCost, OutputEval, OutputStages, OutputTerms, PredictionFeedback,
};

fn main() {
    let n: usize = std::env::args().nth(1).map_or(100, |s| s.parse().unwrap());
    let feedback = std::env::args().nth(2).as_deref() == Some("feedback");
    let (mut c, mut x) = if feedback {
        let ocp = OcpDefinition {
            prediction_feedback: Some(PredictionFeedback {
                offsets: ControlHorizon::Moves(2),
                gain: FeedbackGain::Lqr,
                region: 50.0,
                output_costs_outside: true,
                pump: None,
            }),
            outputs: OutputTerms {
                costs: vec![OutputCost {
                    output: 0,
                    weight: 5e3,
                    reference: 0.05383,
                    stages: OutputStages::Both,
                }],
                bounds: Vec::new(),
            },
            ..OcpDefinition::furuta_default()
        };
        let c = NmpcController::with_outputs(
            Nominal,
            ocp,
            ControllerSettings::furuta(),
            OutputEval::new(&Nominal),
        )
        .unwrap();
        (c, [0.0, 0.0, 2.5, 0.0])
    } else {
        let mut def = OcpDefinition::furuta_default();
        if let Some(hp) = std::env::args()
            .nth(2)
            .and_then(|s| s.parse::<usize>().ok())
        {
            def.prediction_horizon = hp;
            def.control_horizon = hp.into();
        }
        let c = NmpcController::new(Nominal, def, ControllerSettings::furuta()).unwrap();
        (c, [0.0; 4])
    };
    for _ in 0..40 + n {
        let r = c.step(&x);
        x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 50);
    }
    println!("{x:?}");
}
