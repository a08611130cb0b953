//! Every victim on the final map of a multi-person scenario against the people, and every
//! identity switch with its time: a diagnostic for map hygiene (false victims, duplicates,
//! switches), separate from the scored table.
//! `cargo run --release -p sarmap-eval --example site_victims -- [SCENARIO] [SEEDS] [VARIANT]`
//! (environment: `TRACE_VICTIMS`, `TRACE_LOCS`, `REID_CHECK`, `WINDOW`; see the code).
#![allow(clippy::unwrap_used)]

use sarmap_eval::*;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "disaster-site".into());
    let seeds: u64 = args.next().map_or(Ok(1), |s| s.parse())?;
    let only = args.next();
    let s = sarmap_sim::Scenario::builtin(&name)?;
    let mut cfg = fusion_config_for(&s);
    // WINDOW=s: another reordering window (s), e.g. one that covers the drone's 120 ms latency.
    if let Ok(v) = std::env::var("WINDOW") {
        cfg.tracker.reorder_window_s = v.parse().unwrap();
    }
    for seed in 0..seeds {
        let run = s.generate(seed)?;
        for (variant, robots) in variants(&s) {
            if only.as_deref().is_some_and(|o| o != variant) {
                continue;
            }
            let ids: Vec<&str> = robots.iter().map(String::as_str).collect();
            let sub = run.filter_robots(&ids);
            let out = run_fusion(&sub.messages, cfg.clone())?;
            let sc = score(&variant, &s, &out, &run.truth);
            println!(
                "seed {seed} {variant}: victims {} false {:?} missed {:?} switches {:?} gospa {:.2}",
                out.victims.len(),
                sc.false_victims,
                sc.missed_people,
                sc.id_switches,
                sc.gospa_m.unwrap_or(f64::NAN)
            );
            let t0 = run.start_ns;
            for (robot, c) in &out.counters.robots {
                if !c.dropped.is_empty() {
                    println!("  {robot} dropped {:?}", c.dropped);
                }
            }
            // TRACE_LOCS=t0,t1,x,y,r: every localization between t0 and t1 s within r m of
            // (x, y), beside the walker's true position: for chasing what dragged a track.
            if let Ok(w) = std::env::var("TRACE_LOCS") {
                let w: Vec<f64> = w.split(',').filter_map(|x| x.parse().ok()).collect();
                assert_eq!(w.len(), 5, "TRACE_LOCS=t0,t1,x,y,r");
                for l in &out.localizations {
                    let ts = (l.stamp_ns - t0) as f64 * 1e-9;
                    if ts >= w[0]
                        && ts <= w[1]
                        && (l.position[0] - w[2]).hypot(l.position[1] - w[3]) < w[4]
                    {
                        let q = run
                            .truth
                            .position_at("p-walking", l.stamp_ns)
                            .unwrap_or([f64::NAN; 3]);
                        println!(
                            "    loc {ts:.2} {} {:?} ({:.2},{:.2}) sigma {:.2} m walker ({:.2},{:.2}) score {:.2} posture {:?}",
                            l.robot,
                            l.method,
                            l.position[0],
                            l.position[1],
                            (l.covariance_xy[0] + l.covariance_xy[3]).sqrt(),
                            q[0],
                            q[1],
                            l.score,
                            l.posture.as_ref().map(|p| p.class)
                        );
                    }
                }
            }
            if let Ok(want) = std::env::var("TRACE_VICTIMS") {
                // Which robot fed which victim when, with the measurement's error to the
                // nearest person: for chasing duplicates.
                let want: Vec<u64> = want.split(',').filter_map(|x| x.parse().ok()).collect();
                let mut f = sarmap_fusion::Fusion::new(cfg.clone())?;
                let mut locs: Vec<sarmap_fusion::Localized> = Vec::new();
                for (t, m) in &sub.messages {
                    let _ = f.ingest(m, *t);
                    locs.extend(f.drain_localizations());
                    for ev in f.advance(*t) {
                        match ev {
                            sarmap_fusion::FusionEvent::VictimUpdated {
                                id,
                                stamp_ns,
                                robot,
                            } if want.contains(&id) => {
                                let l = locs
                                    .iter()
                                    .rev()
                                    .find(|l| l.stamp_ns == stamp_ns && l.robot == robot);
                                let v = f.victim(id).unwrap();
                                println!(
                                    "    v{id} {:>6.2}s {robot:>5} meas {:?} victim ({:.2},{:.2})",
                                    (stamp_ns - t0) as f64 * 1e-9,
                                    l.map(|l| format!(
                                        "({:.2},{:.2}) {:?}",
                                        l.position[0], l.position[1], l.method
                                    )),
                                    v.position_enu[0],
                                    v.position_enu[1]
                                );
                            }
                            other @ (sarmap_fusion::FusionEvent::VictimBorn { .. }
                            | sarmap_fusion::FusionEvent::VictimLost { .. }
                            | sarmap_fusion::FusionEvent::VictimReacquired { .. }) => {
                                println!("    {other:?}")
                            }
                            _ => {}
                        }
                    }
                }
            }
            // REID_CHECK=1: every re-identification and fold judged against the truth: the
            // person nearest the victim at its last update before, and nearest after.
            if std::env::var("REID_CHECK").is_ok() {
                let nearest = |p: [f64; 3], t: i64| {
                    run.truth
                        .targets
                        .keys()
                        .filter_map(|k| {
                            let q = run.truth.position_at(k, t)?;
                            Some((k.clone(), (q[0] - p[0]).hypot(q[1] - p[1])))
                        })
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .filter(|x| x.1 < 2.0)
                        .map(|x| x.0)
                };
                let mut f = sarmap_fusion::Fusion::new(cfg.clone())?;
                let mut who: std::collections::BTreeMap<u64, String> = Default::default();
                let (mut right, mut wrong) = (0, 0);
                let mut judge = |ok: bool,
                                 stamp_ns: i64,
                                 what: String,
                                 was: Option<&String>,
                                 now: Option<&String>| {
                    if ok {
                        right += 1
                    } else {
                        wrong += 1
                    }
                    println!(
                        "    {what} {:.1}s: was {was:?} now {now:?}{}",
                        (stamp_ns - t0) as f64 * 1e-9,
                        if ok { "" } else { "  WRONG" }
                    );
                };
                for (t, m) in &sub.messages {
                    let _ = f.ingest(m, *t);
                    for ev in f.advance(*t) {
                        use sarmap_fusion::FusionEvent as E;
                        match ev {
                            E::VictimUpdated { id, stamp_ns, .. } => {
                                if let Some(k) =
                                    f.victim(id).and_then(|v| nearest(v.position_enu, stamp_ns))
                                {
                                    who.insert(id, k);
                                }
                            }
                            E::VictimReacquired {
                                id,
                                stamp_ns,
                                unseen_s,
                            } => {
                                let now =
                                    f.victim(id).and_then(|v| nearest(v.position_enu, stamp_ns));
                                let ok = now.is_some() && now.as_ref() == who.get(&id);
                                let what = format!("reid v{id} unseen {unseen_s:.1}s");
                                judge(ok, stamp_ns, what, who.get(&id), now.as_ref());
                            }
                            E::VictimMerged { id, into, stamp_ns } => {
                                let ok = who.contains_key(&id) && who.get(&id) == who.get(&into);
                                let what = format!("fold v{id} into v{into}");
                                judge(ok, stamp_ns, what, who.get(&id), who.get(&into));
                            }
                            _ => {}
                        }
                    }
                }
                println!("  reid check: {right} right, {wrong} wrong");
            }
            // Localization error against the nearest person (within 3 m: clutter excluded),
            // per robot and method: bias, spread and NEES (2 dof: 2 when honest).
            let mut per: std::collections::BTreeMap<String, Vec<(f64, f64, f64)>> =
                Default::default();
            for l in &out.localizations {
                let near = run
                    .truth
                    .targets
                    .keys()
                    .filter_map(|k| run.truth.position_at(k, l.stamp_ns))
                    .map(|q| [l.position[0] - q[0], l.position[1] - q[1]])
                    .min_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])));
                let Some(e) = near.filter(|e| e[0].hypot(e[1]) < 3.0) else {
                    continue;
                };
                let c = l.covariance_xy;
                let det = c[0] * c[3] - c[1] * c[2];
                let nees =
                    (c[3] * e[0] * e[0] - (c[1] + c[2]) * e[0] * e[1] + c[0] * e[1] * e[1]) / det;
                per.entry(format!("{}/{:?}", l.robot, l.method))
                    .or_default()
                    .push((e[0].hypot(e[1]), nees, (c[0] + c[3]).sqrt()));
            }
            for (k, v) in &per {
                let n = v.len() as f64;
                let mut nees: Vec<f64> = v.iter().map(|x| x.1).collect();
                nees.sort_by(f64::total_cmp);
                println!(
                    "  {k}: n {} mean err {:.2} m, claimed sigma {:.2} m, NEES mean {:.1} median {:.1}",
                    v.len(),
                    v.iter().map(|x| x.0).sum::<f64>() / n,
                    v.iter().map(|x| x.2).sum::<f64>() / n,
                    nees.iter().sum::<f64>() / n,
                    nees[nees.len() / 2]
                );
            }
            for v in &out.victims {
                let near = run
                    .truth
                    .targets
                    .keys()
                    .filter_map(|k| {
                        run.truth.position_at(k, v.last_seen_ns).map(|q| {
                            (
                                k.clone(),
                                (q[0] - v.position_enu[0]).hypot(q[1] - v.position_enu[1]),
                            )
                        })
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                println!(
                    "  v{:<4} {:>6.1}..{:>6.1}s obs {:>4} by {:?} at ({:>6.2},{:>6.2}) nearest {} {:.2} m live {}",
                    v.id,
                    (v.first_seen_ns - t0) as f64 * 1e-9,
                    (v.last_seen_ns - t0) as f64 * 1e-9,
                    v.observations,
                    v.seen_by,
                    v.position_enu[0],
                    v.position_enu[1],
                    near.0,
                    near.1,
                    out.snapshots
                        .last()
                        .is_some_and(|(_, l)| l.iter().any(|(id, _)| *id == v.id))
                );
            }
            // Switch events: which person changed track when.
            let mut last: std::collections::BTreeMap<String, u64> = Default::default();
            for (t, est) in &out.snapshots {
                for k in run.truth.targets.keys() {
                    let Some(q) = run.truth.position_at(k, *t) else {
                        continue;
                    };
                    let best = est
                        .iter()
                        .map(|(id, p)| (*id, (p[0] - q[0]).hypot(p[1] - q[1])))
                        .filter(|x| x.1 < 2.0)
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    if let Some((id, _)) = best
                        && let Some(prev) = last.insert(k.clone(), id)
                        && prev != id
                    {
                        println!(
                            "  switch {:>6.1}s {k}: v{prev} -> v{id}",
                            (*t - t0) as f64 * 1e-9
                        );
                    }
                }
            }
        }
    }
    Ok(())
}
