use super::*;
use proptest::prelude::*;

fn victim(id: u64, x: f64, y: f64, var: f64, first: i64, robot: &str) -> Victim {
    Victim {
        id,
        status: VictimStatus::Detected,
        priority: None,
        class: "person".into(),
        position_enu: [x, y, 0.0],
        velocity_enu: [0.0, 0.0],
        covariance_xy: [var, 0.0, 0.0, var],
        geodetic: None,
        first_seen_ns: first,
        last_seen_ns: first + 1_000,
        seen_by: vec![robot.into()],
        observations: 10,
        score: 0.8,
        posture: None,
        skeleton: None,
        note: None,
        stations: Vec::new(),
    }
}

fn map(station: &str, number: u32, victims: Vec<Victim>) -> StationMap {
    StationMap {
        v: 1,
        mission: "m".into(),
        station: station.into(),
        number,
        sent_ns: 0,
        victims,
    }
}

fn action(
    origin: &str,
    seq: u64,
    hlc: i64,
    target: (&str, u64),
    kind: CrewActionKind,
) -> MeshAction {
    MeshAction {
        origin: origin.into(),
        seq,
        hlc,
        targets: vec![TrackRef {
            station: target.0.into(),
            track: target.1,
        }],
        action: CrewAction {
            victim: 0,
            stamp_ns: hlc,
            author: "medic".into(),
            kind,
        },
    }
}

#[test]
fn one_person_seen_by_two_stations_is_one_victim_with_both_tracks() {
    let a = map("north", 1, vec![victim(3, 10.0, 5.0, 0.04, 100, "drone1")]);
    let b = map("south", 2, vec![victim(7, 10.4, 5.2, 0.16, 50, "ugv2")]);
    let m = mission_map(
        &[&a, &b],
        &ActionLog::default(),
        &AssociationConfig::default(),
    );
    assert_eq!(m.len(), 1, "{m:?}");
    let v = &m[0];
    // South saw it first: its track names the victim.
    assert_eq!(v.id, mission_id(2, 7));
    assert_eq!(v.seen_by, vec!["drone1".to_string(), "ugv2".to_string()]);
    assert_eq!(v.stations.len(), 2);
    assert_eq!(
        (v.stations[0].station.as_str(), v.stations[0].track),
        ("north", 3)
    );
    assert_eq!(v.observations, 20);
    assert_eq!(v.first_seen_ns, 50);
    // Between the two, nearer the more certain north track.
    assert!(
        v.position_enu[0] > 10.0 && v.position_enu[0] < 10.2,
        "{:?}",
        v.position_enu
    );
    // Covariance intersection never claims more certainty than the best member.
    assert!(v.covariance_xy[0] >= 0.04 - 1e-12 && v.covariance_xy[0] < 0.16);
}

#[test]
fn two_tracks_of_one_station_stay_two_victims_and_a_chain_does_not_join_far_tracks() {
    let a = map(
        "a",
        1,
        vec![
            victim(1, 0.0, 0.0, 0.01, 0, "r1"),
            victim(2, 0.5, 0.0, 0.01, 0, "r1"),
        ],
    );
    let m = mission_map(&[&a], &ActionLog::default(), &AssociationConfig::default());
    assert_eq!(m.len(), 2);

    // 0 — 1.4 — 2.8 m along x, gate 1.5 m: a–b and b–c are near, a–c is not.
    let a = map("a", 1, vec![victim(1, 0.0, 0.0, 0.01, 0, "r1")]);
    let b = map("b", 2, vec![victim(1, 1.4, 0.0, 0.01, 0, "r2")]);
    let c = map("c", 3, vec![victim(1, 2.8, 0.0, 0.01, 0, "r3")]);
    let m = mission_map(
        &[&a, &b, &c],
        &ActionLog::default(),
        &AssociationConfig::default(),
    );
    assert_eq!(m.len(), 2, "{m:#?}");
    assert!(m.iter().any(|v| v.stations.len() == 2));
    assert!(m.iter().any(|v| v.stations.len() == 1));
}

#[test]
fn different_classes_never_join() {
    let a = map("a", 1, vec![victim(1, 0.0, 0.0, 0.01, 0, "r1")]);
    let mut ball = victim(1, 0.1, 0.0, 0.01, 0, "r2");
    ball.class = "sports ball".into();
    let b = map("b", 2, vec![ball]);
    let m = mission_map(
        &[&a, &b],
        &ActionLog::default(),
        &AssociationConfig::default(),
    );
    assert_eq!(m.len(), 2);
}

#[test]
fn the_gate_grows_with_uncertainty_up_to_its_ceiling() {
    let cfg = AssociationConfig::default();
    // σ = 1 m each: 3σ gate = 3 m.
    let a = map("a", 1, vec![victim(1, 0.0, 0.0, 0.5, 0, "r1")]);
    let b = map("b", 2, vec![victim(1, 2.5, 0.0, 0.5, 0, "r2")]);
    assert_eq!(mission_map(&[&a, &b], &ActionLog::default(), &cfg).len(), 1);
    // σ = 10 m: capped at 5 m.
    let a = map("a", 1, vec![victim(1, 0.0, 0.0, 50.0, 0, "r1")]);
    let b = map("b", 2, vec![victim(1, 6.0, 0.0, 50.0, 0, "r2")]);
    assert_eq!(mission_map(&[&a, &b], &ActionLog::default(), &cfg).len(), 2);
}

#[test]
fn crew_decisions_are_latest_writer_wins_by_clock_whatever_the_arrival_order() {
    let acts = [
        action("a", 1, 100, ("a", 1), CrewActionKind::Confirm),
        action("b", 1, 300, ("b", 4), CrewActionKind::Rescued),
        action("a", 2, 200, ("a", 1), CrewActionKind::Note("leg".into())),
        action(
            "c",
            1,
            250,
            ("b", 4),
            CrewActionKind::SetPriority(Priority::Urgent),
        ),
    ];
    let maps = [
        map("a", 1, vec![victim(1, 0.0, 0.0, 0.01, 0, "r1")]),
        map("b", 2, vec![victim(4, 0.2, 0.0, 0.01, 5, "r2")]),
    ];
    let refs: Vec<&StationMap> = maps.iter().collect();
    let mut first: Option<Vec<Victim>> = None;
    for order in [[0, 1, 2, 3], [3, 2, 1, 0], [1, 3, 0, 2]] {
        let mut log = ActionLog::default();
        for i in order {
            assert!(log.insert(acts[i].clone()));
        }
        // A copy received again is the same entry.
        assert!(!log.insert(acts[0].clone()));
        assert_eq!(log.len(), 4);
        let m = mission_map(&refs, &log, &AssociationConfig::default());
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].status, VictimStatus::Rescued);
        assert_eq!(m[0].priority, Some(Priority::Urgent));
        assert_eq!(m[0].note.as_deref(), Some("leg"));
        match &first {
            None => first = Some(m),
            Some(f) => assert_eq!(f, &m),
        }
    }
}

#[test]
fn a_decision_taken_after_seeing_another_wins_even_with_a_slow_clock() {
    let mut log = ActionLog::default();
    log.insert(action("a", 1, 5_000, ("a", 1), CrewActionKind::Rescued));
    // Station b's clock is 4 s behind: its reopen, taken after it saw the rescue, still wins.
    let hlc = log.next_hlc(1_000);
    assert!(hlc > 5_000);
    log.insert(action("b", 1, hlc, ("a", 1), CrewActionKind::Reopen));
    let crew = log.crew_of(&[TrackRef {
        station: "a".into(),
        track: 1,
    }]);
    assert_eq!(crew.status, Some(VictimStatus::Detected));
}

#[test]
fn known_is_the_gapless_prefix_and_missing_for_fills_the_gaps() {
    let mut log = ActionLog::default();
    for s in [1, 2, 4] {
        log.insert(action("a", s, s as i64, ("a", 1), CrewActionKind::Confirm));
    }
    log.insert(action("b", 1, 9, ("a", 1), CrewActionKind::Confirm));
    let known = log.known();
    assert_eq!(known.get("a"), Some(&2));
    assert_eq!(known.get("b"), Some(&1));
    assert_eq!(log.next_seq("a"), 5);
    let mut peer = BTreeMap::new();
    peer.insert("a".to_string(), 1);
    let miss = log.missing_for(&peer, 100);
    let ids: Vec<(String, u64)> = miss.iter().map(|a| (a.origin.clone(), a.seq)).collect();
    assert_eq!(ids, vec![("a".into(), 2), ("a".into(), 4), ("b".into(), 1)]);
    assert_eq!(log.missing_for(&peer, 2).len(), 2);
}

#[test]
fn bad_maps_and_actions_are_refused_with_a_reason() {
    let mut m = map("a", 1, vec![victim(1, f64::NAN, 0.0, 0.01, 0, "r")]);
    assert_eq!(m.check("m", 100).unwrap_err().reason, "bad_victim");
    m.victims[0].position_enu[0] = 1.0;
    assert!(m.check("m", 100).is_ok());
    assert_eq!(m.check("other", 100).unwrap_err().reason, "wrong_mission");
    assert_eq!(m.check("m", 0).unwrap_err().reason, "too_many_victims");
    m.number = 0;
    assert_eq!(m.check("m", 100).unwrap_err().reason, "bad_station");
    m.number = 1;
    m.station = "no/slash".into();
    assert_eq!(m.check("m", 100).unwrap_err().reason, "bad_station");

    let mut a = action("a", 1, 1, ("a", 1), CrewActionKind::Confirm);
    assert!(a.check(64).is_ok());
    a.action.author = "x".repeat(65);
    assert_eq!(a.check(64).unwrap_err().reason, "bad_action");
    a.action.author = "medic".into();
    a.targets.clear();
    assert!(a.check(64).is_err());
    a = action("a", 0, 1, ("a", 1), CrewActionKind::Confirm);
    assert!(a.check(64).is_err());
}

#[test]
fn mission_ids_round_trip_and_stay_exact_in_a_browser() {
    let id = mission_id(MAX_STATION_NUMBER, ID_STRIDE - 1);
    assert!(id < (1u64 << 53));
    assert_eq!(split_mission_id(id), (MAX_STATION_NUMBER, ID_STRIDE - 1));
    assert_eq!(split_mission_id(mission_id(3, 42)), (3, 42));
}

proptest! {
    // The property the mesh rests on: the mission map depends on the maps and the log, not on
    // the order they were heard in.
    #[test]
    fn the_mission_map_does_not_depend_on_arrival_order(
        pts in proptest::collection::vec((0u8..4, -5.0f64..5.0, -5.0f64..5.0, 0.01f64..1.0, 0i64..100), 1..14),
        rot in 0usize..4,
    ) {
        let mut maps: Vec<StationMap> = (0..4).map(|s| map(&format!("s{s}"), s + 1, vec![])).collect();
        for (k, (s, x, y, var, first)) in pts.iter().enumerate() {
            maps[*s as usize].victims.push(victim(k as u64 + 1, *x, *y, *var, *first, "r"));
        }
        let fwd: Vec<&StationMap> = maps.iter().collect();
        let mut other: Vec<&StationMap> = maps.iter().rev().collect();
        other.rotate_left(rot);
        let cfg = AssociationConfig::default();
        let a = mission_map(&fwd, &ActionLog::default(), &cfg);
        let b = mission_map(&other, &ActionLog::default(), &cfg);
        prop_assert_eq!(&a, &b);
        // Every track is in exactly one victim, and no victim holds two tracks of a station.
        let total: usize = a.iter().map(|v| v.stations.len()).sum();
        prop_assert_eq!(total, pts.len());
        for v in &a {
            let st: BTreeSet<&str> = v.stations.iter().map(|s| s.station.as_str()).collect();
            prop_assert_eq!(st.len(), v.stations.len());
            prop_assert!(v.position_enu.iter().all(|c| c.is_finite()));
        }
    }
}

#[test]
fn shared_maps_carry_no_skeleton_and_a_joined_victim_keeps_the_one_its_station_has() {
    let mut own = victim(1, 0.0, 0.0, 0.01, 0, "r1");
    own.skeleton = Some(vec![None; 17]);
    let shared = shareable(&own);
    assert!(shared.skeleton.is_none());
    assert_eq!(
        Victim {
            skeleton: None,
            ..own.clone()
        },
        shared
    );
    // The other station's copy is fresher but has no skeleton: the local one is drawn.
    let mut other = victim(9, 0.1, 0.0, 0.01, 0, "r2");
    other.last_seen_ns = own.last_seen_ns + 1_000_000;
    let a = map("a", 1, vec![own.clone()]);
    let b = map("b", 2, vec![shareable(&other)]);
    let m = mission_map(
        &[&a, &b],
        &ActionLog::default(),
        &AssociationConfig::default(),
    );
    assert_eq!(m.len(), 1);
    assert_eq!(m[0].skeleton, own.skeleton);
    assert_eq!(m[0].last_seen_ns, other.last_seen_ns);
}

#[test]
fn labels_name_the_station_on_a_shared_mission_and_stay_short_on_one_station() {
    let a = map("north", 1, vec![victim(3, 0.0, 0.0, 0.01, 0, "r1")]);
    let m = mission_map(&[&a], &ActionLog::default(), &AssociationConfig::default());
    assert_eq!(m[0].label(), "V1-3");
    assert_eq!(victim(3, 0.0, 0.0, 0.01, 0, "r1").label(), "V3");
}
