//! ONNX Runtime session for an Ultralytics YOLO export, with its metadata.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::TensorRef;
use thiserror::Error;

use crate::decode::{DecodeError, Layout, Task};

/// Model loading and inference failures.
#[derive(Debug, Error)]
pub enum ModelError {
    /// ONNX Runtime's shared library was not found.
    #[error(
        "ONNX Runtime library not found ({detail}). Fix: `pip install onnxruntime==1.32.0` and set \
         ORT_DYLIB_PATH (or `[model] ort_library` in the agent config) to \
         .../site-packages/onnxruntime/capi/libonnxruntime.so.1.32.0"
    )]
    NoRuntime {
        /// What was tried.
        detail: String,
    },
    /// ONNX Runtime reported an error.
    #[error("ONNX Runtime: {op}: {detail}")]
    Ort {
        /// What was being done.
        op: &'static str,
        /// Its message.
        detail: String,
    },
    /// Metadata or I/O shapes are not an Ultralytics export.
    #[error("model {path}: {detail}")]
    Metadata {
        /// Model file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// Output does not fit the task.
    #[error(transparent)]
    Decode(#[from] DecodeError),
}

fn ort_err<E: std::fmt::Display>(op: &'static str) -> impl FnOnce(E) -> ModelError {
    move |e| ModelError::Ort {
        op,
        detail: e.to_string(),
    }
}

/// Which execution provider runs the model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// CPU (always available).
    #[default]
    Cpu,
    /// NVIDIA CUDA (needs `onnxruntime-gpu`).
    Cuda,
    /// NVIDIA TensorRT (needs `onnxruntime-gpu` and TensorRT).
    Tensorrt,
}

/// Session settings.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// ONNX model file (an Ultralytics export).
    pub path: PathBuf,
    /// ONNX Runtime shared library; else `ORT_DYLIB_PATH`.
    pub ort_library: Option<PathBuf>,
    /// Execution provider; falls back to CPU with a warning when unavailable.
    pub provider: Provider,
    /// Intra-op threads (0: ONNX Runtime's default, one per core).
    pub threads: usize,
    /// Let idle intra-op threads spin-wait for work (ONNX Runtime's own default). Off here: on
    /// a small robot computer the spinning threads take the CPU the capture/decode thread and
    /// the rest of the robot need (measured in docs/performance.md).
    pub spinning: bool,
}

/// Ultralytics metadata read from the ONNX custom metadata map.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Task.
    pub task: Task,
    /// Class names by id.
    pub names: Vec<String>,
    /// Keypoint shape `(count, values per point)` for pose.
    pub kpt_shape: Option<(usize, usize)>,
    /// Network input `(height, width)`.
    pub imgsz: (u32, u32),
    /// Largest stride.
    pub stride: u32,
}

/// Parses Ultralytics' `names` value, a Python dict repr such as `{0: 'person', 1: "a 'b'"}`.
pub fn parse_names(s: &str) -> Result<Vec<String>, String> {
    let body = s
        .trim()
        .strip_prefix('{')
        .and_then(|b| b.strip_suffix('}'))
        .ok_or_else(|| format!("names {s:?} is not a dict"))?;
    let mut out: Vec<(usize, String)> = Vec::new();
    let mut rest = body.trim();
    while !rest.is_empty() {
        let colon = rest
            .find(':')
            .ok_or_else(|| format!("names: missing ':' near {rest:?}"))?;
        let id: usize = rest[..colon]
            .trim()
            .parse()
            .map_err(|_| format!("names: bad id {:?}", &rest[..colon]))?;
        let v = rest[colon + 1..].trim_start();
        let q = v
            .chars()
            .next()
            .ok_or_else(|| "names: missing value".to_string())?;
        if q != '\'' && q != '"' {
            return Err(format!("names: value for {id} is not quoted"));
        }
        let mut name = String::new();
        let mut chars = v[1..].char_indices();
        let mut end = None;
        while let Some((i, c)) = chars.next() {
            match c {
                '\\' => {
                    if let Some((_, e)) = chars.next() {
                        name.push(e);
                    }
                }
                c if c == q => {
                    end = Some(i + 2);
                    break;
                }
                c => name.push(c),
            }
        }
        let end = end.ok_or_else(|| format!("names: unterminated value for {id}"))?;
        out.push((id, name));
        rest = v[end..].trim_start().trim_start_matches(',').trim_start();
    }
    out.sort_by_key(|(i, _)| *i);
    if out.iter().enumerate().any(|(k, (i, _))| k != *i) {
        return Err("names: ids are not 0..n".into());
    }
    Ok(out.into_iter().map(|(_, n)| n).collect())
}

fn parse_int_list(s: &str) -> Result<Vec<i64>, String> {
    let b = s
        .trim()
        .trim_start_matches(['[', '('])
        .trim_end_matches([']', ')']);
    b.split(',')
        .filter(|t| !t.trim().is_empty())
        .map(|t| {
            t.trim()
                .parse::<i64>()
                .map_err(|_| format!("{s:?} is not a list of integers"))
        })
        .collect()
}

/// Finds ONNX Runtime: the configured path, else `ORT_DYLIB_PATH`.
pub fn resolve_library(configured: Option<&Path>) -> Result<PathBuf, ModelError> {
    let p = configured
        .map(Path::to_path_buf)
        .or_else(|| std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from));
    match p {
        Some(p) if p.is_file() => Ok(p),
        Some(p) => Err(ModelError::NoRuntime {
            detail: format!("{} does not exist", p.display()),
        }),
        None => Err(ModelError::NoRuntime {
            detail: "neither [model] ort_library nor ORT_DYLIB_PATH is set".into(),
        }),
    }
}

static INIT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
static ENV: std::sync::OnceLock<ort::environment::Environment> = std::sync::OnceLock::new();

fn environment(lib: &Path) -> Result<&'static ort::environment::Environment, ModelError> {
    let r = INIT.get_or_init(|| {
        let b = ort::init_from(lib).map_err(|e| format!("{}: {e}", lib.display()))?;
        let env = b
            .with_name("sarmap-agent")
            .build()
            .map_err(|e| e.to_string())?;
        let _ = ENV.set(env);
        Ok(())
    });
    r.clone()
        .map_err(|detail| ModelError::NoRuntime { detail })?;
    ENV.get().ok_or_else(|| ModelError::NoRuntime {
        detail: "environment not created".into(),
    })
}

/// Registers `want` when the loaded library was built with it; otherwise warns and keeps CPU
/// (a robot keeps detecting on a CPU-only install rather than refusing to start).
fn register_provider(
    mut builder: ort::session::builder::SessionBuilder,
    want: Provider,
    lib: &Path,
) -> (ort::session::builder::SessionBuilder, Provider) {
    use ort::ep::ExecutionProvider;
    let (available, ep) = match want {
        Provider::Cpu => return (builder, Provider::Cpu),
        Provider::Cuda => (
            ort::ep::CUDA::is_available().unwrap_or(false),
            ort::ep::CUDA::default().build(),
        ),
        Provider::Tensorrt => (
            ort::ep::TensorRT::is_available().unwrap_or(false),
            ort::ep::TensorRT::default().build(),
        ),
    };
    if !available {
        tracing::warn!(provider = ?want, library = %lib.display(), "execution provider not in this ONNX Runtime build (install onnxruntime-gpu); using CPU");
        return (builder, Provider::Cpu);
    }
    match builder.with_execution_providers([ep.error_on_failure()]) {
        Ok(b) => (b, want),
        Err(e) => {
            tracing::warn!(provider = ?want, error = %e, "execution provider failed to register; using CPU");
            builder = e.recover();
            (builder, Provider::Cpu)
        }
    }
}

/// A loaded model.
pub struct Model {
    session: Session,
    /// Metadata.
    pub info: ModelInfo,
    /// Output layout.
    pub layout: Layout,
    /// Provider actually in use.
    pub provider: Provider,
    input_name: String,
    output_name: String,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("info", &self.info)
            .field("layout", &self.layout)
            .field("provider", &self.provider)
            .finish()
    }
}

impl Model {
    /// Loads an Ultralytics ONNX export.
    pub fn load(cfg: &ModelConfig) -> Result<Self, ModelError> {
        let lib = resolve_library(cfg.ort_library.as_deref())?;
        let env = environment(&lib)?;
        let meta_err = |detail: String| ModelError::Metadata {
            path: cfg.path.clone(),
            detail,
        };
        if !cfg.path.is_file() {
            return Err(meta_err("file not found".into()));
        }
        let mut builder = Session::builder(env)
            .map_err(ort_err("session builder"))?
            .with_intra_op_spinning(cfg.spinning)
            .map_err(ort_err("intra-op spinning"))?;
        if cfg.threads > 0 {
            builder = builder
                .with_intra_threads(cfg.threads)
                .map_err(ort_err("intra threads"))?;
        }
        let (builder, provider) = register_provider(builder, cfg.provider, &lib);
        let mut builder = builder;
        let session = builder
            .commit_from_file(&cfg.path)
            .map_err(ort_err("load model"))?;
        let md = session.metadata().map_err(ort_err("metadata"))?;
        let task: Task = md
            .custom("task")
            .ok_or_else(|| meta_err("no `task` metadata (not an Ultralytics export?)".into()))?
            .parse()?;
        let names = parse_names(
            &md.custom("names")
                .ok_or_else(|| meta_err("no `names` metadata".into()))?,
        )
        .map_err(meta_err)?;
        let kpt_shape = match md.custom("kpt_shape") {
            Some(s) => match parse_int_list(&s).map_err(meta_err)?.as_slice() {
                [n, d] if *n > 0 && *d > 0 => Some((*n as usize, *d as usize)),
                other => return Err(meta_err(format!("kpt_shape {other:?} is not [n, dims]"))),
            },
            None => None,
        };
        let stride = md
            .custom("stride")
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(32);
        drop(md);
        let input = session
            .inputs()
            .first()
            .ok_or_else(|| meta_err("no inputs".into()))?;
        let input_name = input.name().to_string();
        let in_shape: Vec<i64> = input
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .unwrap_or_default();
        let output = session
            .outputs()
            .first()
            .ok_or_else(|| meta_err("no outputs".into()))?;
        let output_name = output.name().to_string();
        let out_shape: Vec<i64> = output
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .unwrap_or_default();
        let imgsz = match in_shape.as_slice() {
            [1, 3, h, w] if *h > 0 && *w > 0 => (*h as u32, *w as u32),
            other => {
                return Err(meta_err(format!(
                    "input {input_name} has shape {other:?}, expected [1, 3, H, W]"
                )));
            }
        };
        let (channels, anchors) = match out_shape.as_slice() {
            [1, c, n] if *c > 0 && *n > 0 => (*c as usize, *n as usize),
            other => {
                return Err(meta_err(format!(
                    "output {output_name} has shape {other:?}, expected [1, C, N]"
                )));
            }
        };
        let layout = Layout::new(task, Some(names.len()), kpt_shape, channels, anchors)?;
        let info = ModelInfo {
            task,
            names,
            kpt_shape,
            imgsz,
            stride,
        };
        Ok(Model {
            session,
            info,
            layout,
            provider,
            input_name,
            output_name,
        })
    }

    /// Runs the network on a letterboxed NCHW tensor (`3 * h * w` floats) and copies `output0`
    /// into `out` (flat [C, N]).
    pub fn infer(&mut self, input: &[f32], out: &mut Vec<f32>) -> Result<(), ModelError> {
        let (h, w) = (self.info.imgsz.0 as usize, self.info.imgsz.1 as usize);
        let t = TensorRef::from_array_view(([1usize, 3, h, w], input))
            .map_err(ort_err("input tensor"))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => t])
            .map_err(ort_err("run"))?;
        let (_, data) = outputs[self.output_name.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(ort_err("extract output"))?;
        out.clear();
        out.extend_from_slice(data);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn parses_ultralytics_names_repr() {
        let n = parse_names("{0: 'person', 1: 'sports ball', 2: \"it's\"}").unwrap();
        assert_eq!(n, vec!["person", "sports ball", "it's"]);
        assert!(parse_names("{0: 'a', 2: 'b'}").is_err());
        assert!(parse_names("person").is_err());
        assert_eq!(parse_int_list("[17, 3]").unwrap(), vec![17, 3]);
    }
}
