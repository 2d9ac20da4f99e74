//! The `furuta` command line. Subcommands so far: `plant` (the open-loop plant under an input
//! table). `simulate`, `control` and `run-all` come with the NMPC.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{value_parser, Arg, ArgMatches, Command};
use furuta::generated::furuta_full;
use furuta::runtime::log::write_atomic;
use furuta::runtime::open_loop::{open_loop, open_loop_csv, InputTable};

fn cli() -> Command {
    Command::new("furuta")
        .about("Lagrangian -> exact dynamics and Jacobians; NMPC swing-up of a Furuta pendulum")
        .subcommand(
            Command::new("plant")
                .about(
                    "Simulate the plant (full model, the spec's parameters) open loop under an \
                     input table; CSV t,theta0,theta0_dot,theta1,theta1_dot,tau1,tau2,energy at \
                     every integration step",
                )
                .arg(
                    Arg::new("x0")
                        .long("x0")
                        .required(true)
                        .allow_hyphen_values(true)
                        .value_name("a,b,c,d")
                        .help("initial state theta0,theta0_dot,theta1,theta1_dot [rad, rad/s]"),
                )
                .arg(
                    Arg::new("input")
                        .long("input")
                        .required(true)
                        .value_name("FILE.csv")
                        .value_parser(value_parser!(PathBuf))
                        .help("input table t,tau1,tau2; each row held until the next row's time"),
                )
                .arg(
                    Arg::new("duration")
                        .long("duration")
                        .required(true)
                        .value_name("T")
                        .value_parser(value_parser!(f64))
                        .help("simulated time [s]"),
                )
                .arg(
                    Arg::new("dt")
                        .long("dt")
                        .value_name("h")
                        .default_value("0.001")
                        .value_parser(value_parser!(f64))
                        .help("largest RK4 step [s]"),
                )
                .arg(
                    Arg::new("out")
                        .long("out")
                        .value_name("FILE")
                        .value_parser(value_parser!(PathBuf))
                        .help("write the CSV here (whole or not at all) instead of stdout"),
                ),
        )
}

fn parse_x0(text: &str) -> Result<[f64; 4], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|f| f.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<Vec<f64>>>()
        .ok_or_else(|| format!("--x0 `{text}`: expected 4 comma-separated finite numbers"))?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("--x0 `{text}`: expected 4 numbers, found {}", v.len()))
}

fn plant(m: &ArgMatches) -> Result<(), String> {
    let x0 = parse_x0(m.get_one::<String>("x0").map(String::as_str).unwrap_or(""))?;
    let input = m.get_one::<PathBuf>("input").ok_or("--input is required")?;
    let duration = *m
        .get_one::<f64>("duration")
        .ok_or("--duration is required")?;
    let dt = *m.get_one::<f64>("dt").ok_or("--dt is required")?;
    let table = InputTable::load(input).map_err(|e| e.to_string())?;
    let rows =
        open_loop(furuta_full::Nominal, x0, &table, duration, dt).map_err(|e| e.to_string())?;
    let csv = open_loop_csv(&rows);
    match m.get_one::<PathBuf>("out") {
        Some(path) => write_atomic(path, csv.as_bytes()).map_err(|e| e.to_string()),
        None => {
            let mut out = std::io::stdout().lock();
            out.write_all(csv.as_bytes())
                .and_then(|_| out.flush())
                .map_err(|e| format!("writing to stdout: {e}"))
        }
    }
}

fn main() -> ExitCode {
    let matches = cli().get_matches();
    let result = match matches.subcommand() {
        Some(("plant", m)) => plant(m),
        _ => {
            println!("furuta: work in progress (try `furuta plant --help`)");
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("furuta: {e}");
            ExitCode::FAILURE
        }
    }
}
