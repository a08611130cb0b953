//! Prints the CyberZoo evaluation as JSON and writes measurement dumps (same as
//! `sarmap eval cyberzoo --json --dump-measurements F`, without building the CLI).
#![allow(clippy::unwrap_used)]

fn main() {
    let mut args = std::env::args().skip(1);
    let seeds: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(5);
    let dump_path = args.next();
    let mut dumps = Vec::new();
    let mut reports = Vec::new();
    for name in sarmap_sim::CYBERZOO {
        let s = sarmap_sim::Scenario::builtin(name).unwrap();
        let r = sarmap_eval::evaluate_scenario(&s, seeds, Some(&mut dumps)).unwrap();
        eprintln!("{name} done");
        reports.push(r);
    }
    println!("{}", serde_json::to_string_pretty(&reports).unwrap());
    if let Some(p) = dump_path {
        std::fs::write(p, serde_json::to_vec(&dumps).unwrap()).unwrap();
    }
}
