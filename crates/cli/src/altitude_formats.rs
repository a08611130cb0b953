//! Annotation formats `sarmap altitude` reads besides protocol detection frames: COCO JSON and
//! Pascal VOC XML, whose boxes are axis-aligned. Each image becomes one frame; an image may carry
//! the two extra fields the JSON lines take (`known_height_m`, `pitch_from_nadir_deg`).

use anyhow::{Context, bail};
use sarmap_navigation::{AltitudeFrame, AxisBox, VehicleBox};
use std::collections::HashMap;
use std::path::Path;

use crate::altitude::pitch_attitude;

/// Whether a JSON document is a COCO annotation file (has `images` and `annotations`).
pub(crate) fn looks_like_coco(text: &str) -> bool {
    serde_json::from_str::<serde_json::Value>(text)
        .map(|v| v.get("images").is_some() && v.get("annotations").is_some())
        .unwrap_or(false)
}

#[derive(serde::Deserialize)]
struct Coco {
    images: Vec<CocoImage>,
    annotations: Vec<CocoAnnotation>,
    categories: Vec<CocoCategory>,
}

#[derive(serde::Deserialize)]
struct CocoImage {
    id: u64,
    width: u32,
    height: u32,
    #[serde(default)]
    known_height_m: Option<f64>,
    #[serde(default)]
    pitch_from_nadir_deg: Option<f64>,
}

#[derive(serde::Deserialize)]
struct CocoAnnotation {
    image_id: u64,
    category_id: u64,
    bbox: [f64; 4],
    #[serde(default)]
    score: Option<f64>,
    #[serde(default)]
    iscrowd: u8,
}

#[derive(serde::Deserialize)]
struct CocoCategory {
    id: u64,
    name: String,
}

/// One frame per image, in the file's image order; crowd annotations (a group of cars in one
/// box) are left out, a hand annotation scores 1.
pub(crate) fn parse_coco(text: &str) -> anyhow::Result<Vec<(AltitudeFrame, (u32, u32))>> {
    let coco: Coco = serde_json::from_str(text).context("not a COCO annotation file")?;
    let names: HashMap<u64, &str> = coco
        .categories
        .iter()
        .map(|c| (c.id, c.name.as_str()))
        .collect();
    let mut boxes: HashMap<u64, Vec<VehicleBox>> = HashMap::new();
    for (i, a) in coco.annotations.iter().enumerate() {
        if a.iscrowd != 0 {
            continue;
        }
        let Some(name) = names.get(&a.category_id) else {
            bail!(
                "annotation {i}: category_id {} is not in categories",
                a.category_id
            );
        };
        let [x, y, w, h] = a.bbox;
        boxes
            .entry(a.image_id)
            .or_default()
            .push(VehicleBox::Axis(AxisBox {
                class: (*name).to_string(),
                score: a.score.unwrap_or(1.0),
                x_min: x,
                y_min: y,
                x_max: x + w,
                y_max: y + h,
            }));
    }
    Ok(coco
        .images
        .iter()
        .map(|im| {
            (
                AltitudeFrame {
                    frame: im.id,
                    stamp_ns: 0,
                    boxes: boxes.remove(&im.id).unwrap_or_default(),
                    attitude: im.pitch_from_nadir_deg.map(pitch_attitude),
                    known_height_m: im.known_height_m,
                },
                (im.width, im.height),
            )
        })
        .collect())
}

/// Every `*.xml` file of a folder, in name order, as frames 0, 1, ...
pub(crate) fn read_voc_dir(dir: &Path) -> anyhow::Result<Vec<(AltitudeFrame, (u32, u32))>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("xml")))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{} holds no .xml annotation files", dir.display());
    }
    files
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let text =
                std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
            parse_voc(&text, i as u64).with_context(|| format!("{} (Pascal VOC)", f.display()))
        })
        .collect()
}

/// One Pascal VOC annotation. Objects marked `<truncated>1</truncated>` are cut by the image
/// border: they are kept as boxes pushed onto the border they touch at most, so the estimator
/// skips them as truncated whatever the annotator's box says.
pub(crate) fn parse_voc(text: &str, frame: u64) -> anyhow::Result<(AltitudeFrame, (u32, u32))> {
    use quick_xml::events::Event;
    let mut reader = quick_xml::Reader::from_str(text);
    let mut path: Vec<String> = Vec::new();
    let (mut width, mut height) = (None::<u32>, None::<u32>);
    let (mut known, mut pitch) = (None::<f64>, None::<f64>);
    let mut objects: Vec<HashMap<String, String>> = Vec::new();
    loop {
        match reader.read_event().context("malformed XML")? {
            Event::Start(e) => {
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                if name == "object" && path.last().is_some_and(|p| p == "annotation") {
                    objects.push(HashMap::new());
                }
                path.push(name);
            }
            Event::End(_) => {
                path.pop();
            }
            Event::Text(t) => {
                let value = t.decode().context("text")?.trim().to_string();
                let key = path.iter().skip(1).cloned().collect::<Vec<_>>().join("/");
                let num = |what: &str| -> anyhow::Result<f64> {
                    value
                        .parse::<f64>()
                        .with_context(|| format!("<{what}> {value:?} is not a number"))
                };
                match key.as_str() {
                    "size/width" => width = Some(num("width")? as u32),
                    "size/height" => height = Some(num("height")? as u32),
                    "known_height_m" => known = Some(num("known_height_m")?),
                    "pitch_from_nadir_deg" => pitch = Some(num("pitch_from_nadir_deg")?),
                    k if k.starts_with("object/") => {
                        if let Some(o) = objects.last_mut() {
                            o.insert(k["object/".len()..].to_string(), value);
                        }
                    }
                    _ => {}
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    let (Some(w), Some(h)) = (width, height) else {
        bail!("no <size><width>/<height>: the image size decides which boxes the border cuts");
    };
    let mut boxes = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        let get = |k: &str| -> anyhow::Result<f64> {
            let v = o.get(k).with_context(|| format!("object {i}: no <{k}>"))?;
            v.parse()
                .with_context(|| format!("object {i}: <{k}> {v:?} is not a number"))
        };
        let name = o
            .get("name")
            .with_context(|| format!("object {i}: no <name>"))?;
        let mut b = AxisBox {
            class: name.clone(),
            score: 1.0,
            x_min: get("bndbox/xmin")?,
            y_min: get("bndbox/ymin")?,
            x_max: get("bndbox/xmax")?,
            y_max: get("bndbox/ymax")?,
        };
        if o.get("truncated").is_some_and(|t| t == "1") {
            // Snap the edge nearest the border onto it: the annotator says the car is cut.
            let d = [
                b.x_min,
                b.y_min,
                f64::from(w) - b.x_max,
                f64::from(h) - b.y_max,
            ];
            let k = (0..4).min_by(|&a, &c| d[a].total_cmp(&d[c])).unwrap_or(0);
            match k {
                0 => b.x_min = 0.0,
                1 => b.y_min = 0.0,
                2 => b.x_max = f64::from(w),
                _ => b.y_max = f64::from(h),
            }
        }
        boxes.push(VehicleBox::Axis(b));
    }
    Ok((
        AltitudeFrame {
            frame,
            stamp_ns: 0,
            boxes,
            attitude: pitch.map(pitch_attitude),
            known_height_m: known,
        },
        (w, h),
    ))
}
