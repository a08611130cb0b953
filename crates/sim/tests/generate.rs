#![allow(clippy::unwrap_used)]
//! Scenario parsing, determinism and protocol validity of generated runs.

use sarmap_protocol::{Encoding, KeyExpr, Message, decode_message, encode_message};
use sarmap_sim::{BUILTIN, Scenario, SimError};

fn short(name: &str, secs: f64) -> Scenario {
    let mut s = Scenario::builtin(name).unwrap();
    s.duration_s = secs;
    s.markers.retain(|m| m.drop_s < secs);
    s
}

#[test]
fn same_seed_gives_identical_messages_and_other_seeds_differ() {
    let s = short("cyberzoo-1.0", 4.0);
    let a = s.generate(7).unwrap();
    let b = s.generate(7).unwrap();
    let c = s.generate(8).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.messages, c.messages);
}

#[test]
fn every_message_passes_protocol_validation_in_every_builtin() {
    for name in BUILTIN {
        let run = short(name, 15.0).generate(1).unwrap();
        assert!(!run.messages.is_empty(), "{name}: no messages");
        let mut dets = 0;
        for (_, m) in &run.messages {
            let key = KeyExpr::for_message(&run.mission, m).unwrap().to_string();
            for enc in [Encoding::Json, Encoding::Cbor] {
                let bytes = encode_message(m, enc).unwrap();
                let (_, back) = decode_message(&key, &bytes, Some(enc))
                    .unwrap_or_else(|e| panic!("{name}: {e} for {m:?}"));
                assert_eq!(&back, m);
            }
            if let Message::Detections(d) = m {
                dets += d.detections.len();
            }
        }
        assert!(dets > 0, "{name}: nothing was ever detected");
        let t: Vec<i64> = run.messages.iter().map(|(t, _)| *t).collect();
        assert!(
            t.windows(2).all(|w| w[0] <= w[1]),
            "{name}: not in delivery order"
        );
    }
}

#[test]
fn ball_detections_land_near_truth_through_the_homography() {
    let run = short("cyberzoo-1.0", 5.0).generate(3).unwrap();
    let mut h = std::collections::HashMap::new();
    let mut errs = Vec::new();
    for (_, m) in &run.messages {
        match m {
            Message::Camera(c) => {
                h.insert(c.robot.clone(), c.ground_homography.unwrap());
            }
            Message::Detections(d) if d.robot == "drone" => {
                let m = h[&d.robot];
                for det in &d.detections {
                    if det.score < 0.6 {
                        continue;
                    }
                    let (u, v) = det.bbox.center();
                    let w = m[2][0] * u + m[2][1] * v + m[2][2];
                    let x = (m[0][0] * u + m[0][1] * v + m[0][2]) / w;
                    let y = (m[1][0] * u + m[1][1] * v + m[1][2]) / w;
                    let t = run.truth.position_at("ball", d.stamp_ns).unwrap();
                    errs.push(((x - t[0]).powi(2) + (y - t[1]).powi(2)).sqrt());
                }
            }
            _ => {}
        }
    }
    assert!(errs.len() > 100);
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    // Hover jitter (±1.5°) at 3 m and the ball's 0.1 m height give centimetres, not metres.
    assert!(mean < 0.15 && mean > 0.002, "mean homography error {mean}");
}

#[test]
fn parse_errors_name_the_problem() {
    let e = Scenario::from_toml("name = \"x\"\nduration_s = 10\n").unwrap_err();
    assert!(
        matches!(&e, SimError::Parse { message } if message.contains("world")),
        "{e}"
    );
    let e = Scenario::from_toml("name = \"x\"\nduration_s = -1\n[world]\nsize_m = [1, 1]\n")
        .unwrap_err();
    assert!(e.to_string().contains("duration_s"), "{e}");
    let e =
        Scenario::from_toml("name = \"x\"\nduration_s = 1\nbogus = 3\n[world]\nsize_m = [1, 1]\n")
            .unwrap_err();
    assert!(e.to_string().contains("bogus"), "{e}");
    let mut s = Scenario::builtin("cyberzoo-1.0").unwrap();
    s.robots[0].cameras[0].rate_hz = 0.0;
    let e = s.check().unwrap_err();
    assert!(e.to_string().contains("rate_hz"), "{e}");
    let e = Scenario::builtin("nope").unwrap_err();
    assert!(e.to_string().contains("cyberzoo-1.0"), "{e}");
}

#[test]
fn toml_round_trip_of_every_builtin() {
    for name in BUILTIN {
        let s = Scenario::builtin(name).unwrap();
        let back = Scenario::from_toml(&s.to_toml().unwrap()).unwrap();
        assert_eq!(s, back, "{name}");
    }
}

#[test]
fn occluder_hides_the_ball_from_the_drone_in_one_quarter() {
    let run = short("cyberzoo-1.25-obstacles", 10.0).generate(2).unwrap();
    let (mut ne, mut other) = ((0, 0), (0, 0));
    for (_, m) in &run.messages {
        if let Message::Detections(d) = m
            && d.robot == "drone"
        {
            let t = run.truth.position_at("ball", d.stamp_ns).unwrap();
            let seen = d.detections.iter().any(|x| x.score > 0.6);
            let q = if t[0] > 0.4 && t[1] > 0.4 {
                &mut ne
            } else {
                &mut other
            };
            q.0 += 1;
            q.1 += usize::from(seen);
        }
    }
    assert!(ne.0 > 10 && other.0 > 10);
    assert!(
        ne.1 * 10 < ne.0,
        "drone saw the ball behind the tarp {}/{}",
        ne.1,
        ne.0
    );
    assert!(
        other.1 * 10 > other.0 * 8,
        "drone missed the ball in the open {}/{}",
        other.1,
        other.0
    );
}
