#![allow(clippy::unwrap_used)]
//! The real pipeline on short simulated CyberZoo runs, and recordings replayed through it.

use sarmap_eval::{evaluate_run, fusion_config_for, ingest_recording, run_fusion};
use sarmap_protocol::Encoding;
use sarmap_sim::Scenario;

fn short(name: &str, secs: f64) -> Scenario {
    let mut s = Scenario::builtin(name).unwrap();
    s.duration_s = secs;
    s
}

#[test]
fn fused_error_is_bounded_on_a_short_cyberzoo_run() {
    let s = short("cyberzoo-1.0", 12.0);
    let run = s.generate(11).unwrap();
    let res = evaluate_run(&s, &run).unwrap();
    for (v, _) in &res {
        eprintln!("{v:?}");
    }
    let get = |n: &str| res.iter().find(|(v, _)| v.variant == n).unwrap().0.clone();
    let (g, d, f) = (get("ground"), get("drone"), get("fused"));
    let fr = f.rmse_over_r.unwrap();
    assert!(f.n > 100, "fused track too short: {}", f.n);
    assert!(fr < 0.15, "fused RMSE/r {fr}");
    assert!(
        f.area_covered.unwrap() > 0.85,
        "fused area {:?}",
        f.area_covered
    );
    let best = g
        .rmse_over_r
        .unwrap_or(f64::INFINITY)
        .min(d.rmse_over_r.unwrap_or(f64::INFINITY));
    assert!(
        fr <= best * 1.25,
        "fused {fr} much worse than the better single robot {best}"
    );
}

#[test]
fn a_recording_of_a_run_replayed_through_fusion_gives_the_same_map() {
    let s = short("cyberzoo-1.25-cluttered", 6.0);
    let run = s.generate(4).unwrap();
    let direct = run_fusion(&run.messages, fusion_config_for(&s)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    for enc in [Encoding::Json, Encoding::Cbor] {
        sarmap_record::write_messages(
            &path,
            &run.mission,
            run.messages.iter().map(|(t, m)| (*t, m)),
            enc,
        )
        .unwrap();
        let recs = sarmap_record::read(&path).unwrap();
        let replayed = ingest_recording(&recs, fusion_config_for(&s)).unwrap();
        assert!(!direct.victims.is_empty());
        assert_eq!(replayed.victims, direct.victims, "{enc:?}");
        assert_eq!(replayed.histories, direct.histories);
        assert_eq!(replayed.rejected, direct.rejected);
    }
}

#[test]
fn the_final_disaster_map_is_scored_person_by_person() {
    // 40 s of the disaster site, drone alone: it has flown over some people by then. Every
    // victim is either matched to a person or counted false, every person matched or missed,
    // and the matched victims are close (the drone localizes to well under a metre).
    let mut s = short("disaster-site", 40.0);
    s.markers.retain(|m| m.drop_s < s.duration_s);
    let run = s.generate(0).unwrap();
    let res = evaluate_run(&s, &run).unwrap();
    let people = s.targets.len();
    for (v, _) in &res {
        let (f, m) = (v.false_victims.unwrap(), v.missed_people.unwrap());
        let matched = people - m;
        assert_eq!(v.victims, matched + f, "{v:?}");
        if matched > 0 {
            assert!(
                v.matched_mean_m.unwrap() < sarmap_eval::MATCH_CUTOFF_M,
                "{v:?}"
            );
        }
    }
    for (v, _) in &res {
        eprintln!(
            "{} victims {} matched {:?} false {:?} missed {:?}",
            v.variant, v.victims, v.matched_mean_m, v.false_victims, v.missed_people
        );
    }
    let drone = &res.iter().find(|(v, _)| v.variant == "drone").unwrap().0;
    assert!(
        drone.missed_people.unwrap() < people,
        "drone found nobody: {drone:?}"
    );
    assert!(drone.matched_mean_m.unwrap() < 1.0, "{drone:?}");
}

/// Victims on the final map within 2 m of a still person of the disaster site.
fn victims_at(out: &sarmap_eval::FusionOutput, person: [f64; 2]) -> usize {
    out.victims
        .iter()
        .filter(|v| (v.position_enu[0] - person[0]).hypot(v.position_enu[1] - person[1]) < 2.0)
        .count()
}

#[test]
fn one_person_seen_twice_is_one_victim_on_the_final_map() {
    // Disaster site, both robots, the first 25 s, the sitting person at (-8, -10). Seeds 2 and
    // 10: her track is dragged away, a new track starts on her while the old one coasts, and
    // the old one is lost (taken over). (Seed 4's second track, which the tracker merged, came
    // from a detection placed across a corner the ground robot took on the spot, now refused as
    // `pose_turning`: tests/pose_turn.rs in sarmap-fusion; merging itself is tested in
    // sarmap-tracking.)
    let mut s = short("disaster-site", 25.0);
    s.markers.retain(|m| m.drop_s < s.duration_s);
    let sitting = [-8.0, -10.0];
    for seed in [2, 10] {
        let run = s.generate(seed).unwrap();
        let cfg = fusion_config_for(&s);
        let out = run_fusion(&run.messages, cfg.clone()).unwrap();
        assert_eq!(
            victims_at(&out, sitting),
            1,
            "seed {seed}: {:?}",
            out.victims
        );
        // The person's one victim has every robot's sightings.
        let v = out
            .victims
            .iter()
            .find(|v| (v.position_enu[0] - sitting[0]).hypot(v.position_enu[1] - sitting[1]) < 2.0)
            .unwrap();
        assert_eq!(v.seen_by, ["drone", "ugv"], "seed {seed}");

        // Without merging and re-identification, the same stream leaves two.
        let mut off = cfg;
        off.tracker.merge_after_scans = 0;
        off.reacquire_radius_m = 0.0;
        let out = run_fusion(&run.messages, off).unwrap();
        assert_eq!(
            victims_at(&out, sitting),
            2,
            "seed {seed} without: {:?}",
            out.victims
        );
    }
}
