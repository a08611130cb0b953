//! Hyper-parameter search by cross-validation inside the fitting half (even ids): ids are halved
//! so the usual parity split runs within the fitting half; the evaluation half is never touched.
#![allow(clippy::unwrap_used)]
use sarmap_body::{EvalOptions, Regime, evaluate_annotations, parse_annotations};

fn main() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/coco-keypoints/person_keypoints_val2017_slice.json"
    );
    let json = std::fs::read_to_string(path).unwrap();
    let anns: Vec<_> = parse_annotations(&json)
        .unwrap()
        .into_iter()
        .filter(|a| a.id % 2 == 0)
        .map(|mut a| {
            a.id /= 2;
            a
        })
        .collect();
    let args: Vec<String> = std::env::args().collect();
    let ks: Vec<usize> = args.get(1).map_or(vec![4], |s| {
        s.split(',').map(|v| v.parse().unwrap()).collect()
    });
    let shr: Vec<f64> = args.get(2).map_or(vec![40.0], |s| {
        s.split(',').map(|v| v.parse().unwrap()).collect()
    });
    let temps: Vec<f64> = args.get(3).map_or(vec![0.5], |s| {
        s.split(',').map(|v| v.parse().unwrap()).collect()
    });
    let noises: Vec<f64> = args.get(4).map_or(vec![1e-3], |s| {
        s.split(',').map(|v| v.parse().unwrap()).collect()
    });
    let up = std::env::var("UPRIGHT").is_ok();
    for &k in &ks {
        for &s in &shr {
            for &t in &temps {
                for &n in &noises {
                    let mut o = EvalOptions::default();
                    o.mixture.components = k;
                    o.mixture.shrinkage = s;
                    o.mixture.temperature = t;
                    o.mixture.obs_noise = n;
                    o.gaussian.obs_noise = n;
                    o.mixture.upright = up;
                    o.mixture.em_iters = std::env::var("ITERS").map_or(15, |v| v.parse().unwrap());
                    o.learned_min_labelled =
                        std::env::var("LML").map_or(10, |v| v.parse().unwrap());
                    let t0 = std::time::Instant::now();
                    let r = evaluate_annotations(&anns, &o).unwrap();
                    let g: Vec<f64> = Regime::ALL
                        .iter()
                        .map(|&rg| r.get(rg, "gaussian").unwrap().mean)
                        .collect();
                    let m: Vec<f64> = Regime::ALL
                        .iter()
                        .map(|&rg| r.get(rg, "mixture+").unwrap().mean)
                        .collect();
                    let f = |v: &[f64]| {
                        v.iter()
                            .map(|x| format!("{x:.3}"))
                            .collect::<Vec<_>>()
                            .join(" ")
                    };
                    println!(
                        "K={k} shr={s} T={t} noise={n}: gauss {} | mix {} | {:.1}s",
                        f(&g),
                        f(&m),
                        t0.elapsed().as_secs_f64()
                    );
                }
            }
        }
    }
}
