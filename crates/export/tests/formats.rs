#![allow(clippy::unwrap_used, clippy::type_complexity)]
//! Each export parsed back with an independent parser (geojson, quick-xml, csv) and checked
//! against the map it came from.

use quick_xml::events::Event;
use sarmap_export::{
    CotOptions, MapView, cot_delete, cot_event_list, cot_events, csv, ellipse, foxglove_geojson,
    geojson, kml, kml_network_link, push_to_tak,
};
use sarmap_geometry::{EnuFrame, Geodetic};
use sarmap_protocol::{
    Priority, RobotState, RobotsSnapshot, Victim, VictimStatus, VictimsSnapshot,
};
use std::collections::HashMap;
use std::io::Read;

const T0: i64 = 1_765_600_000_000_000_000;

fn victim(id: u64, x: f64, y: f64, status: VictimStatus, cov: [f64; 4]) -> Victim {
    Victim {
        id,
        status,
        priority: if id == 2 {
            Some(Priority::Urgent)
        } else {
            None
        },
        class: if id == 3 {
            "sports ball".into()
        } else {
            "person".into()
        },
        position_enu: [x, y, 0.0],
        velocity_enu: [0.0, 0.0],
        covariance_xy: cov,
        geodetic: None,
        first_seen_ns: T0,
        last_seen_ns: T0 + id as i64 * 1_000_000_000,
        seen_by: vec!["drone1".into(), "ugv1".into()],
        observations: 10 * id,
        score: 0.9,
        posture: None,
        skeleton: None,
        note: if id == 1 {
            Some("leg trapped, <needs> \"stretcher\", A&E".into())
        } else {
            None
        },
        stations: Vec::new(),
    }
}

fn map() -> (VictimsSnapshot, RobotsSnapshot, EnuFrame) {
    let v = VictimsSnapshot {
        v: 1,
        mission: "delft-1".into(),
        stamp_ns: T0 + 5_000_000_000,
        victims: vec![
            victim(1, 10.0, 20.0, VictimStatus::Confirmed, [4.0, 0.0, 0.0, 1.0]),
            victim(
                2,
                -35.5,
                7.25,
                VictimStatus::Detected,
                [0.25, 0.1, 0.1, 0.5],
            ),
            victim(
                3,
                0.0,
                -100.0,
                VictimStatus::FalseAlarm,
                [1.0, 0.0, 0.0, 1.0],
            ),
        ],
    };
    let r = RobotsSnapshot {
        v: 1,
        mission: "delft-1".into(),
        stamp_ns: T0,
        robots: vec![RobotState {
            robot: "drone1".into(),
            kind: "drone".into(),
            position_enu: Some([5.0, 5.0, 12.0]),
            orientation: None,
            heading_deg: Some(-90.0),
            pose_source: None,
            pose_quality: None,
            last_seen_ns: Some(T0),
            accepted: 1,
            rejected: 0,
            rejected_by_reason: Default::default(),
            dropped: 0,
            dropped_by_reason: Default::default(),
            shed: 0,
            shed_by_reason: Default::default(),
            cameras: vec![],
        }],
    };
    let f = EnuFrame::new(Geodetic {
        lat_deg: 51.99,
        lon_deg: 4.37,
        alt_m: 45.0,
    });
    (v, r, f)
}

#[test]
fn geojson_wgs84_round_trips_through_the_geojson_crate() {
    let (v, r, f) = map();
    let m = MapView::new(&v).with_robots(&r).with_origin(&f);
    let text = serde_json::to_string(&geojson(&m).unwrap()).unwrap();
    let fc: ::geojson::FeatureCollection = text
        .parse::<::geojson::GeoJson>()
        .unwrap()
        .try_into()
        .unwrap();
    assert_eq!(fc.features.len(), 4);
    for (feat, vic) in fc.features.iter().zip(&v.victims) {
        let ::geojson::Value::Point(c) = &feat.geometry.as_ref().unwrap().value else {
            panic!("not a point")
        };
        let back = f.to_enu(&Geodetic {
            lat_deg: c[1],
            lon_deg: c[0],
            alt_m: c[2],
        });
        assert!(
            (back.x - vic.position_enu[0]).abs() < 1e-6
                && (back.y - vic.position_enu[1]).abs() < 1e-6
        );
        assert_eq!(feat.property("id").unwrap().as_u64(), Some(vic.id));
    }
    let raw: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(raw["sarmap:frame"], "wgs84");
    assert_eq!(raw["features"][1]["properties"]["priority"], "urgent");
    assert_eq!(raw["features"][2]["properties"]["status"], "false_alarm");
}

#[test]
fn geojson_without_origin_says_local_frame_and_keeps_metres() {
    let (v, _, _) = map();
    let g = geojson(&MapView::new(&v)).unwrap();
    assert_eq!(g["sarmap:frame"], "enu_local_m");
    assert_eq!(g["features"][1]["geometry"]["coordinates"][0], -35.5);
    assert_eq!(g["features"][1]["geometry"]["coordinates"][1], 7.25);
    assert!(foxglove_geojson(&MapView::new(&v)).is_err());
    assert!(kml(&MapView::new(&v)).is_err());
    assert!(cot_events(&MapView::new(&v), T0, &CotOptions::default()).is_err());
}

#[test]
fn foxglove_message_embeds_a_valid_collection_with_styles() {
    let (v, r, f) = map();
    let msg = foxglove_geojson(&MapView::new(&v).with_robots(&r).with_origin(&f)).unwrap();
    let inner = msg["geojson"].as_str().unwrap();
    let fc: ::geojson::FeatureCollection = inner
        .parse::<::geojson::GeoJson>()
        .unwrap()
        .try_into()
        .unwrap();
    assert_eq!(fc.features.len(), 4);
    for feat in &fc.features {
        let style = feat.property("style").unwrap();
        assert!(style["color"].as_str().unwrap().starts_with('#'));
        assert!(feat.property("name").unwrap().is_string());
    }
}

/// Element paths → texts, from an XML document, failing on malformed XML.
fn xml_texts(
    doc: &str,
) -> (
    Vec<String>,
    HashMap<String, Vec<String>>,
    Vec<HashMap<String, String>>,
) {
    let mut rd = quick_xml::Reader::from_str(doc);
    let (mut stack, mut texts, mut attrs) = (
        Vec::<String>::new(),
        HashMap::<String, Vec<String>>::new(),
        Vec::new(),
    );
    let mut elems = Vec::new();
    // Text arrives in pieces around entity references: collect it and flush at each tag.
    let mut cur = String::new();
    loop {
        let ev = rd.read_event().unwrap();
        if !matches!(ev, Event::Text(_) | Event::GeneralRef(_)) && !cur.trim().is_empty() {
            texts
                .entry(stack.join("/"))
                .or_default()
                .push(std::mem::take(&mut cur));
        }
        if !matches!(ev, Event::Text(_) | Event::GeneralRef(_)) {
            cur.clear();
        }
        match ev {
            ev @ (Event::Start(_) | Event::Empty(_)) => {
                let (e, is_start) = match &ev {
                    Event::Start(e) => (e, true),
                    Event::Empty(e) => (e, false),
                    _ => unreachable!(),
                };
                let name = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
                let mut a = HashMap::new();
                a.insert("@".into(), name.clone());
                for at in e.attributes() {
                    let at = at.unwrap();
                    a.insert(
                        String::from_utf8(at.key.as_ref().to_vec()).unwrap(),
                        at.unescape_value().unwrap().into_owned(),
                    );
                }
                attrs.push(a);
                elems.push(name.clone());
                // Empty elements have no End event: only Start ones go on the stack.
                if is_start {
                    stack.push(name);
                }
            }
            Event::End(_) => {
                stack.pop();
            }
            Event::Text(t) => cur.push_str(&t.decode().unwrap()),
            Event::GeneralRef(r) => {
                let name = r.decode().unwrap();
                cur.push_str(&quick_xml::escape::unescape(&format!("&{name};")).unwrap());
            }
            Event::Eof => break,
            _ => {}
        }
    }
    assert!(stack.is_empty(), "unclosed elements: {stack:?}");
    (elems, texts, attrs)
}

#[test]
fn kml_parses_with_one_styled_placemark_per_victim() {
    let (v, r, f) = map();
    let doc = kml(&MapView::new(&v).with_robots(&r).with_origin(&f)).unwrap();
    let (elems, texts, _) = xml_texts(&doc);
    assert_eq!(elems.iter().filter(|e| *e == "Placemark").count(), 4);
    assert_eq!(elems.iter().filter(|e| *e == "Style").count(), 5);
    let styles = &texts["kml/Document/Folder/Placemark/styleUrl"];
    assert_eq!(
        styles[..3],
        [
            "#status-confirmed",
            "#status-detected",
            "#status-false_alarm"
        ]
    );
    let coords = &texts["kml/Document/Folder/Placemark/Point/coordinates"];
    let c: Vec<f64> = coords[1].split(',').map(|s| s.parse().unwrap()).collect();
    let back = f.to_enu(&Geodetic {
        lat_deg: c[1],
        lon_deg: c[0],
        alt_m: c[2],
    });
    assert!((back.x + 35.5).abs() < 1e-3 && (back.y - 7.25).abs() < 1e-3);
    // The note's markup characters survive escaping.
    assert!(
        texts["kml/Document/Folder/Placemark/description"][0]
            .contains("<needs> \"stretcher\", A&E")
    );
    // OGC KML 2.2 orders a Feature's children: TimePrimitive before styleUrl.
    for pm in doc.split("<Placemark").skip(1) {
        if let (Some(t), Some(st)) = (pm.find("<TimeStamp>"), pm.find("<styleUrl>")) {
            assert!(t < st, "TimeStamp after styleUrl: {pm}");
        }
    }
    assert_eq!(doc.matches("<TimeStamp>").count(), v.victims.len());
    // Nothing loads from the internet: the viewer's default icon takes the style's colour.
    assert!(
        !doc.contains("<Icon>") && !doc.contains("http://maps"),
        "{doc}"
    );
}

#[test]
fn kml_network_link_refreshes_from_the_server() {
    let doc = kml_network_link(
        "sarmap live",
        "http://10.0.0.2:8080/api/v1/map.kml?a=1&b=2",
        10.0,
    )
    .unwrap();
    let (elems, texts, _) = xml_texts(&doc);
    assert!(elems.contains(&"NetworkLink".to_string()));
    assert_eq!(
        texts["kml/NetworkLink/Link/href"],
        ["http://10.0.0.2:8080/api/v1/map.kml?a=1&b=2"]
    );
    assert_eq!(texts["kml/NetworkLink/Link/refreshMode"], ["onInterval"]);
    assert_eq!(texts["kml/NetworkLink/Link/refreshInterval"], ["10"]);
    assert!(kml_network_link("x", "file:///etc/passwd", 10.0).is_err());
    assert!(kml_network_link("x", "http://a", f64::NAN).is_err());
}

#[test]
fn csv_has_a_header_and_one_row_per_victim() {
    let (v, _, f) = map();
    let text = csv(&MapView::new(&v).with_origin(&f)).unwrap();
    let mut rd = csv::Reader::from_reader(text.as_bytes());
    let h = rd.headers().unwrap().clone();
    let col = |n: &str| h.iter().position(|c| c == n).unwrap();
    let rows: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), v.victims.len());
    for (row, vic) in rows.iter().zip(&v.victims) {
        assert_eq!(row[col("id")].parse::<u64>().unwrap(), vic.id);
        assert!((row[col("x_east_m")].parse::<f64>().unwrap() - vic.position_enu[0]).abs() < 1e-3);
        let lat: f64 = row[col("lat_deg")].parse().unwrap();
        let lon: f64 = row[col("lon_deg")].parse().unwrap();
        let back = f.to_enu(&Geodetic {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: 45.0,
        });
        assert!((back.y - vic.position_enu[1]).abs() < 0.01);
        assert_eq!(&row[col("seen_by")], "drone1;ugv1");
    }
    assert_eq!(&rows[0][col("note")], v.victims[0].note.as_deref().unwrap());
    assert_eq!(&rows[1][col("priority")], "urgent");
    // A crew note that a spreadsheet would run as a formula is written as text.
    let mut evil = v.clone();
    evil.victims[1].note = Some("=HYPERLINK(\"http://evil.example\",\"x\")".into());
    let text = csv(&MapView::new(&evil).with_origin(&f)).unwrap();
    let mut rd = csv::Reader::from_reader(text.as_bytes());
    let rows: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    assert_eq!(
        &rows[1][col("note")],
        "'=HYPERLINK(\"http://evil.example\",\"x\")"
    );
    // Negative coordinates stay numbers.
    assert!(rows.iter().any(|r| r[col("x_east_m")].starts_with('-')));
    // Without an origin the WGS84 columns are present but empty.
    let local = csv(&MapView::new(&v)).unwrap();
    let mut rd = csv::Reader::from_reader(local.as_bytes());
    assert_eq!(&rd.records().next().unwrap().unwrap()[col("lat_deg")], "");
}

fn parse_time(s: &str) -> i64 {
    // YYYY-MM-DDTHH:MM:SS.mmmZ relative check: compare as strings is valid for one format, but
    // turn into ms since epoch via days-from-civil to compare durations.
    let (y, m, d) = (
        s[0..4].parse::<i64>().unwrap(),
        s[5..7].parse::<i64>().unwrap(),
        s[8..10].parse::<i64>().unwrap(),
    );
    let (hh, mm, ss, ms) = (
        s[11..13].parse::<i64>().unwrap(),
        s[14..16].parse::<i64>().unwrap(),
        s[17..19].parse::<i64>().unwrap(),
        s[20..23].parse::<i64>().unwrap(),
    );
    let y2 = if m <= 2 { y - 1 } else { y };
    let era = y2.div_euclid(400);
    let yoe = y2 - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    ((days * 86_400 + hh * 3600 + mm * 60 + ss) * 1000 + ms) * 1_000_000
}

#[test]
fn cot_events_are_consistent_with_the_tracks() {
    let (v, r, f) = map();
    let now = T0 + 60_000_000_000;
    let opts = CotOptions::default();
    let evs = cot_events(
        &MapView::new(&v).with_robots(&r).with_origin(&f),
        now,
        &opts,
    )
    .unwrap();
    assert_eq!(evs.len(), 4);
    for (ev, vic) in evs.iter().zip(&v.victims) {
        let (_, texts, attrs) = xml_texts(ev);
        let event = attrs.iter().find(|a| a["@"] == "event").unwrap();
        let point = attrs.iter().find(|a| a["@"] == "point").unwrap();
        assert_eq!(event["uid"], format!("sarmap.delft-1.victim.{}", vic.id));
        assert_eq!(
            event["type"],
            if vic.class == "person" {
                "b-r-f-h-c"
            } else {
                "a-u-G"
            }
        );
        let (t, start, stale) = (
            parse_time(&event["time"]),
            parse_time(&event["start"]),
            parse_time(&event["stale"]),
        );
        assert_eq!(t, now);
        assert_eq!(start, vic.last_seen_ns);
        assert!(stale > t, "stale {stale} <= time {t}");
        match vic.status {
            VictimStatus::Confirmed => assert_eq!(stale, vic.last_seen_ns + 86_400_000_000_000),
            VictimStatus::FalseAlarm => assert_eq!(stale, now + 1_000_000_000),
            _ => assert_eq!(stale, vic.last_seen_ns + 600_000_000_000),
        }
        let ce: f64 = point["ce"].parse().unwrap();
        assert!((ce - ellipse(vic.covariance_xy).unwrap().0).abs() < 0.01);
        let lat: f64 = point["lat"].parse().unwrap();
        let lon: f64 = point["lon"].parse().unwrap();
        let hae: f64 = point["hae"].parse().unwrap();
        let back = f.to_enu(&Geodetic {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: hae,
        });
        assert!(
            (back.x - vic.position_enu[0]).abs() < 1e-3
                && (back.y - vic.position_enu[1]).abs() < 1e-3
        );
        assert!(texts["event/detail/remarks"][0].contains(&format!("victim {}", vic.id)));
        let contact = attrs.iter().find(|a| a["@"] == "contact").unwrap();
        let mark = match vic.status {
            VictimStatus::Detected => String::new(),
            VictimStatus::Confirmed => " (confirmed)".into(),
            VictimStatus::Rescued => " (rescued)".into(),
            VictimStatus::FalseAlarm => " (false_alarm)".into(),
        };
        assert_eq!(
            contact["callsign"],
            format!("V{} {}{mark}", vic.id, vic.class)
        );
    }
    let (_, _, robot) = xml_texts(&evs[3]);
    assert_eq!(robot[0]["type"], "a-f-A-M-F-Q");
    assert_eq!(
        robot.iter().find(|a| a["@"] == "track").unwrap()["course"],
        "270.0"
    );
    assert!(
        cot_events(
            &MapView::new(&v).with_origin(&f),
            now,
            &CotOptions {
                stale_after_s: -1.0,
                ..opts
            }
        )
        .is_err()
    );
}

#[test]
fn old_tracks_are_stale_but_never_before_time() {
    let (v, _, f) = map();
    let now = T0 + 3 * 86_400_000_000_000;
    let evs = cot_events(
        &MapView::new(&v).with_origin(&f),
        now,
        &CotOptions::default(),
    )
    .unwrap();
    for ev in evs {
        let (_, _, attrs) = xml_texts(&ev);
        assert_eq!(parse_time(&attrs[0]["stale"]), now + 1_000_000_000);
    }
}

#[test]
fn tak_push_streams_parseable_events_over_tcp() {
    let (v, _, f) = map();
    let evs = cot_events(
        &MapView::new(&v).with_origin(&f),
        T0,
        &CotOptions::default(),
    )
    .unwrap();
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut buf = String::new();
        s.read_to_string(&mut buf).unwrap();
        buf
    });
    let n = push_to_tak(&addr, &evs, std::time::Duration::from_secs(5)).unwrap();
    assert_eq!(n, 3);
    let got = server.join().unwrap();
    let docs: Vec<&str> = got.lines().filter(|l| !l.is_empty()).collect();
    assert_eq!(docs.len(), 3);
    for (d, vic) in docs.iter().zip(&v.victims) {
        let (_, _, attrs) = xml_texts(d);
        assert_eq!(attrs[0]["uid"], format!("sarmap.delft-1.victim.{}", vic.id));
    }
    // Nobody listening: a clear error naming the address.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let dead_addr = dead.local_addr().unwrap().to_string();
    drop(dead);
    let err = push_to_tak(&dead_addr, &evs, std::time::Duration::from_secs(2)).unwrap_err();
    assert!(err.to_string().contains(&dead_addr));
}

#[test]
fn non_finite_positions_are_refused() {
    let (mut v, _, f) = map();
    v.victims[0].position_enu[0] = f64::NAN;
    let m = MapView::new(&v).with_origin(&f);
    assert!(geojson(&m).is_err());
    assert!(kml(&m).is_err());
    assert!(csv(&m).is_err());
    assert!(cot_events(&m, T0, &CotOptions::default()).is_err());
}

#[test]
fn a_feed_tells_a_changed_event_from_a_regenerated_one() {
    let (v, _, f) = map();
    let view = MapView::new(&v).with_origin(&f);
    let opts = CotOptions::default();
    let a = cot_event_list(&view, T0 + 1_000_000_000, &opts).unwrap();
    let b = cot_event_list(&view, T0 + 9_000_000_000, &opts).unwrap();
    for ((x, y), vic) in a.iter().zip(&b).zip(&v.victims) {
        assert_eq!(x.uid, y.uid);
        assert_ne!(x.xml, y.xml, "generated at another time");
        if vic.status == VictimStatus::FalseAlarm {
            // Stale one second after each generation: every one differs (the live feed deletes
            // false alarms instead of sending them).
            assert_ne!(x.content(), y.content());
            continue;
        }
        assert_eq!(x.content(), y.content(), "same victim, same content");
        assert!(!x.content().contains(" time=\""));
        assert!(
            x.content().contains(" start=\""),
            "only the generation time is left out"
        );
    }
    let mut moved = v.clone();
    moved.victims[0].position_enu[0] += 0.5;
    let c = cot_event_list(&MapView::new(&moved).with_origin(&f), T0, &opts).unwrap();
    assert_ne!(c[0].content(), a[0].content(), "a move is a change");
    assert_eq!(c[1].content(), a[1].content());

    let d = cot_delete(&a[0].uid, a[0].cot_type, T0);
    let (_, _, attrs) = xml_texts(&d);
    assert_eq!(attrs[0]["type"], "t-x-d-d");
    let link = attrs.iter().find(|x| x["@"] == "link").unwrap();
    assert_eq!(link["uid"], a[0].uid);
    assert_eq!(link["type"], a[0].cot_type);
    assert!(attrs.iter().any(|x| x["@"] == "__forcedelete"));
    assert!(parse_time(&attrs[0]["stale"]) > parse_time(&attrs[0]["time"]));
}
