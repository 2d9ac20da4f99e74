//! Prints the standalone generated code of a spec and its op counts:
//! `cargo run -p model-spec --example print_model -- model-spec/specs/furuta_full.toml`
use model_spec::{cse::op_count, standalone_file, EmitOptions, MathBackend};

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "model-spec/specs/furuta_full.toml".into());
    let model = match model_spec::compile_file(std::path::Path::new(&path)) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let opts = EmitOptions {
        math: MathBackend::Std,
        spec_label: path.clone(),
    };
    println!("{}", standalone_file(&model, &opts, false));
    let f = &model.folded;
    eprintln!("dynamics ops: {:?}", op_count(&model.graph, &f.xdot));
    eprintln!(
        "dynamics+jacobians ops: {:?}",
        op_count(&model.graph, &f.jacobian_outputs())
    );
}
