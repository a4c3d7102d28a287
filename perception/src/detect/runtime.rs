//! Finding and loading ONNX Runtime (`libonnxruntime.so`) at run time, and its execution providers.
//!
//! `ort` is built with `load-dynamic`: nothing is linked or downloaded at build time. The library comes
//! from the pip package `onnxruntime`, whose wheel carries it; `scripts/get_onnxruntime.sh` copies it
//! into `./.onnxruntime/`. It is looked for, in order, at the configured path, at `ORT_DYLIB_PATH`, in a
//! `.onnxruntime/` folder beside the working directory or the executable or any folder above them, and
//! last under its plain name through the dynamic loader's search path (`LD_LIBRARY_PATH`). A missing
//! library, or one older than the C API `ort` was built for (ONNX Runtime 1.`ort::MINOR_VERSION`), is an
//! error that names every place looked at.

use super::DetectError;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The file name the loader and the wheel use.
pub const LIBRARY_NAME: &str = "libonnxruntime.so";
/// The folder `scripts/get_onnxruntime.sh` fills.
pub const LOCAL_FOLDER: &str = ".onnxruntime";

/// Where ONNX Runtime runs a model: the CPU, or a GPU provider of the machines that have one. A GPU
/// provider that cannot start (no CUDA, a CPU-only wheel) falls back to the CPU, as ONNX Runtime does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    #[default]
    Cpu,
    Cuda,
    TensorRt,
}

impl std::str::FromStr for Provider {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            "tensorrt" => Ok(Self::TensorRt),
            other => Err(format!(
                "unknown execution provider {other:?} (cpu, cuda, tensorrt)"
            )),
        }
    }
}

/// How to reach ONNX Runtime and how it runs. A configured `library`, else `ORT_DYLIB_PATH`, is the one
/// place looked at: a path the user chose is never silently replaced by another library.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// An explicit `libonnxruntime.so`; when set, the only place looked at.
    pub library: Option<PathBuf>,
    /// Execution providers in order of preference; the CPU is always the last resort.
    pub providers: Vec<Provider>,
    /// Threads of one inference (ONNX Runtime's intra-op pool); `None` leaves ONNX Runtime's default.
    pub threads: Option<usize>,
    /// GPU index for CUDA and TensorRT.
    pub device_id: i32,
}

impl RuntimeConfig {
    /// The places looked at for the library, in order.
    pub fn candidates(&self) -> Vec<PathBuf> {
        self.candidates_given(std::env::var_os("ORT_DYLIB_PATH"))
    }

    fn candidates_given(&self, ort_dylib_path: Option<std::ffi::OsString>) -> Vec<PathBuf> {
        if let Some(path) = &self.library {
            return vec![path.clone()];
        }
        if let Some(env) = ort_dylib_path.filter(|v| !v.is_empty()) {
            return vec![PathBuf::from(env)];
        }
        let mut out = Vec::new();
        let mut starts = Vec::new();
        if let Ok(cwd) = std::env::current_dir() {
            starts.push(cwd);
        }
        if let Some(dir) = std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_path_buf))
        {
            starts.push(dir);
        }
        for start in starts {
            for dir in start.ancestors() {
                let p = dir.join(LOCAL_FOLDER).join(LIBRARY_NAME);
                if !out.contains(&p) {
                    out.push(p);
                }
            }
        }
        out.push(PathBuf::from(LIBRARY_NAME));
        out
    }

    pub(super) fn execution_providers(&self) -> Vec<ort::ep::ExecutionProviderDispatch> {
        self.providers
            .iter()
            .filter_map(|p| match p {
                Provider::Cpu => None,
                Provider::Cuda => Some(
                    ort::ep::CUDA::default()
                        .with_device_id(self.device_id)
                        .build(),
                ),
                Provider::TensorRt => Some(
                    ort::ep::TensorRT::default()
                        .with_device_id(self.device_id)
                        .build(),
                ),
            })
            .collect()
    }
}

/// The process's one ONNX Runtime: the library loaded (its path) and the environment, or why not.
static RUNTIME: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> =
    OnceLock::new();

/// Loads ONNX Runtime once per process (the first configuration wins, as the loader allows one
/// library), returning its environment.
pub fn environment(
    cfg: &RuntimeConfig,
) -> Result<&'static ort::environment::Environment, DetectError> {
    let loaded = RUNTIME.get_or_init(|| load(cfg));
    loaded
        .as_ref()
        .map(|(_, env)| env)
        .map_err(|e| DetectError::Runtime(e.clone()))
}

/// The path of the library this process loaded, if it did.
pub fn loaded_library() -> Option<&'static Path> {
    RUNTIME
        .get()
        .and_then(|r| r.as_ref().ok())
        .map(|(p, _)| p.as_path())
}

fn load(cfg: &RuntimeConfig) -> Result<(PathBuf, ort::environment::Environment), String> {
    let candidates = cfg.candidates();
    let mut tried = Vec::new();
    for path in &candidates {
        let plain_name = path.as_os_str() == LIBRARY_NAME;
        if !plain_name && !path.exists() {
            tried.push(format!("{} (not there)", path.display()));
            continue;
        }
        // A file that is there but does not load, or is too old, is the answer: say so, do not go on
        // to another library the user did not choose.
        match ort::init_from(path) {
            Ok(builder) => {
                let env = builder
                    .with_name("harvester")
                    .build()
                    .map_err(|e| format!("ONNX Runtime at {}: {e}", path.display()))?;
                return Ok((path.clone(), env));
            }
            Err(e) if plain_name => {
                tried.push(format!("{LIBRARY_NAME} on the loader's search path ({e})"))
            }
            Err(e) => {
                return Err(format!("ONNX Runtime at {}: {e}", path.display()));
            }
        }
    }
    Err(format!(
        "ONNX Runtime ({LIBRARY_NAME}) not found; looked at: {}. Run `bash scripts/get_onnxruntime.sh` \
         (copies it from the pip wheel `onnxruntime` into ./{LOCAL_FOLDER}/), or set ORT_DYLIB_PATH",
        tried.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chosen_library_is_the_only_candidate() {
        let cfg = RuntimeConfig {
            library: Some(PathBuf::from("/nowhere/libonnxruntime.so")),
            ..Default::default()
        };
        let only = vec![PathBuf::from("/nowhere/libonnxruntime.so")];
        assert_eq!(cfg.candidates_given(Some("/elsewhere/lib.so".into())), only);
        let by_env = RuntimeConfig::default().candidates_given(Some("/elsewhere/lib.so".into()));
        assert_eq!(by_env, vec![PathBuf::from("/elsewhere/lib.so")]);
    }

    #[test]
    fn the_search_walks_up_to_a_local_folder_and_ends_with_the_plain_name() {
        let c = RuntimeConfig::default().candidates_given(None);
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(c[0], cwd.join(LOCAL_FOLDER).join(LIBRARY_NAME));
        assert!(c.contains(&cwd.parent().unwrap().join(LOCAL_FOLDER).join(LIBRARY_NAME)));
        assert_eq!(c.last().unwrap(), &PathBuf::from(LIBRARY_NAME));
    }

    #[test]
    fn providers_parse_from_config_words() {
        assert_eq!("CUDA".parse::<Provider>(), Ok(Provider::Cuda));
        assert_eq!("tensorrt".parse::<Provider>(), Ok(Provider::TensorRt));
        assert!("vulkan".parse::<Provider>().unwrap_err().contains("vulkan"));
    }
}
