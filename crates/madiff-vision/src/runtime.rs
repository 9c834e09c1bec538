//! ONNX Runtime, loaded at run time from the shared library of the PyPI `onnxruntime` wheel.
//!
//! The library is looked up as every asset is ([`madiff_files::assets`]): `$MADIFF_ONNXRUNTIME`,
//! then `onnxruntime/libonnxruntime.so` below `$MADIFF_ASSETS` or below the `.assets/` that
//! `scripts/setup-assets.sh` installs in a clone. Nothing is downloaded, at build or at run time.
//! A GPU build of the library (the `onnxruntime-gpu` wheel) adds the CUDA execution provider;
//! asking for `cuda` with a CPU-only library is an error that says so.

use crate::error::{Result, VisionError};
use ort::ep::ExecutionProvider;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::TensorRef;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Where a model runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Provider {
    /// ONNX Runtime's CPU execution provider.
    Cpu,
    /// The CUDA execution provider on the given GPU.
    Cuda(usize),
}

impl Provider {
    /// Parses `cpu`, `cuda` or `cuda:N` (the `--device` values of the CLI).
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda(0)),
            _ => {
                s.strip_prefix("cuda:").and_then(|n| n.parse().ok()).map(Provider::Cuda).ok_or_else(|| {
                    VisionError::Provider(format!("unknown device {s:?} (cpu, cuda or cuda:N)"))
                })
            }
        }
    }
}

/// The library file ONNX Runtime would be loaded from (see the module doc).
pub fn library_path() -> Option<PathBuf> {
    madiff_files::assets::ONNXRUNTIME.find()
}

/// Loads ONNX Runtime once per process and returns its environment; later calls return the
/// first outcome.
pub fn environment() -> Result<&'static ort::environment::Environment> {
    static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();
    let outcome = ENV.get_or_init(|| {
        let path = library_path().ok_or_else(|| VisionError::RuntimeMissing.to_string())?;
        let load = |message: String| VisionError::RuntimeLoad { path: path.clone(), message }.to_string();
        let builder = ort::init_from(&path).map_err(|e| load(e.to_string()))?;
        builder.with_name("madiff").build().map_err(|e| load(e.to_string()))
    });
    outcome.as_ref().map_err(|m| VisionError::Provider(m.clone()))
}

/// Whether the loaded ONNX Runtime has the CUDA execution provider.
pub fn cuda_available() -> Result<bool> {
    environment()?;
    <ort::ep::CUDA as ExecutionProvider>::is_available()
        .map_err(|e| VisionError::Provider(format!("cannot query ONNX Runtime's providers: {e}")))
}

/// One input tensor: its name in the model, its shape and its values (row-major).
pub struct Input<'a> {
    /// The graph input's name.
    pub name: &'a str,
    /// The tensor's shape.
    pub shape: Vec<usize>,
    /// The values, `shape.iter().product()` of them.
    pub data: &'a [f32],
}

/// One int64 input tensor (token ids, attention masks): its name, shape and values.
pub struct IntInput<'a> {
    /// The graph input's name.
    pub name: &'a str,
    /// The tensor's shape.
    pub shape: Vec<usize>,
    /// The values, `shape.iter().product()` of them.
    pub data: &'a [i64],
}

/// One output tensor read back from a run.
#[derive(Clone, Debug)]
pub struct Output {
    /// The graph output's name.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub data: Vec<f32>,
}

/// An ONNX model ready to run: a session and the file it came from (named in every error).
pub struct OnnxModel {
    session: Session,
    path: PathBuf,
}

impl OnnxModel {
    /// Loads `path` on `provider` with `threads` intra-op threads (0: ONNX Runtime's default).
    pub fn load(path: &Path, provider: Provider, threads: usize) -> Result<Self> {
        let mut builder = Self::builder(path, provider, threads)?;
        let session = builder
            .commit_from_file(path)
            .map_err(|e| VisionError::Onnx { path: path.to_path_buf(), message: e.to_string() })?;
        Ok(Self { session, path: path.to_path_buf() })
    }

    /// Like [`OnnxModel::load`], with the outputs of the last nodes whose names start with
    /// `node_prefixes` added to the model's outputs ([`crate::graph_taps::expose`]); returns the
    /// model and those outputs' names.
    pub fn load_with_taps(
        path: &Path,
        provider: Provider,
        threads: usize,
        node_prefixes: &[&str],
    ) -> Result<(Self, Vec<String>)> {
        let mut builder = Self::builder(path, provider, threads)?;
        let bytes = std::fs::read(path)
            .map_err(|e| VisionError::Onnx { path: path.to_path_buf(), message: e.to_string() })?;
        let (bytes, names) = crate::graph_taps::expose(&bytes, node_prefixes, path)?;
        let session = builder
            .commit_from_memory(&bytes)
            .map_err(|e| VisionError::Onnx { path: path.to_path_buf(), message: e.to_string() })?;
        Ok((Self { session, path: path.to_path_buf() }, names))
    }

    /// A session builder for `path`'s model on `provider` with `threads` intra-op threads.
    fn builder(
        path: &Path,
        provider: Provider,
        threads: usize,
    ) -> Result<ort::session::builder::SessionBuilder> {
        if !path.is_file() {
            return Err(VisionError::ModelMissing {
                path: path.to_path_buf(),
                hint: "no such file (madiff's own models are installed by scripts/setup-assets.sh)".into(),
            });
        }
        let env = environment()?;
        let onnx = |e: &dyn std::fmt::Display| VisionError::Onnx {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut builder = Session::builder(env).map_err(|e| onnx(&e))?;
        builder = builder.with_optimization_level(GraphOptimizationLevel::All).map_err(|e| onnx(&e))?;
        if threads > 0 {
            builder = builder.with_intra_threads(threads).map_err(|e| onnx(&e))?;
        }
        // Idle pool threads sleep instead of spinning: the other stages (decoding, the second
        // model) need the core.
        builder = builder.with_intra_op_spinning(false).map_err(|e| onnx(&e))?;
        if let Provider::Cuda(id) = provider {
            if !cuda_available()? {
                return Err(VisionError::Provider(format!(
                    "device cuda:{id} asked for, but this ONNX Runtime ({}) is CPU-only: install the \
                     library of the onnxruntime-gpu wheel and point $MADIFF_ONNXRUNTIME at it",
                    library_path().map(|p| p.display().to_string()).unwrap_or_default()
                )));
            }
            let cuda = ort::ep::CUDA::default().with_device_id(id as i32).build().error_on_failure();
            builder = builder.with_execution_providers([cuda]).map_err(|e| onnx(&e))?;
        }
        Ok(builder)
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Runs the model on f32 inputs and returns every output as f32, in the graph's order.
    pub fn run(&mut self, inputs: &[Input<'_>]) -> Result<Vec<Output>> {
        self.run_with(inputs, &[])
    }

    /// [`OnnxModel::run`] with int64 inputs beside the f32 ones.
    pub fn run_with(&mut self, inputs: &[Input<'_>], ints: &[IntInput<'_>]) -> Result<Vec<Output>> {
        let path = self.path.clone();
        let onnx =
            |e: &dyn std::fmt::Display| VisionError::Onnx { path: path.clone(), message: e.to_string() };
        let mut values = Vec::with_capacity(inputs.len() + ints.len());
        for input in inputs {
            values.push(self.value(input.name, &input.shape, input.data)?);
        }
        for input in ints {
            values.push(self.value(input.name, &input.shape, input.data)?);
        }
        let outputs = self.session.run(values).map_err(|e| onnx(&e))?;
        let mut out = Vec::with_capacity(outputs.len());
        for (name, value) in outputs.iter() {
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(|e| VisionError::Interface {
                path: self.path.clone(),
                field: name.to_string(),
                message: format!("not an f32 tensor ({e})"),
            })?;
            out.push(Output {
                name: name.to_string(),
                shape: shape.iter().map(|&d| d.max(0) as usize).collect(),
                data: data.to_vec(),
            });
        }
        Ok(out)
    }
}

impl OnnxModel {
    /// One named input value viewing `data` as `shape`, checked to hold as many values.
    fn value<'v, T: ort::value::PrimitiveTensorElementType + std::fmt::Debug + Clone + 'static>(
        &self,
        name: &'v str,
        shape: &[usize],
        data: &'v [T],
    ) -> Result<(std::borrow::Cow<'v, str>, ort::session::SessionInputValue<'v>)> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(VisionError::Interface {
                path: self.path.clone(),
                field: name.to_string(),
                message: format!("shape {shape:?} holds {n} values, {} given", data.len()),
            });
        }
        let tensor = TensorRef::from_array_view((shape.to_vec(), data))
            .map_err(|e| VisionError::Onnx { path: self.path.clone(), message: e.to_string() })?;
        Ok((std::borrow::Cow::Borrowed(name), ort::session::SessionInputValue::from(tensor)))
    }
}

/// Picks the output called `name` from a run's outputs, or says which file lacks it.
pub fn take_output(outputs: &mut Vec<Output>, name: &str, model: &Path) -> Result<Output> {
    let i = outputs.iter().position(|o| o.name == name).ok_or_else(|| VisionError::Interface {
        path: model.to_path_buf(),
        field: name.to_string(),
        message: format!(
            "no such output (the model has {})",
            outputs.iter().map(|o| o.name.as_str()).collect::<Vec<_>>().join(", ")
        ),
    })?;
    Ok(outputs.swap_remove(i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse() {
        assert_eq!(Provider::parse("cpu").unwrap(), Provider::Cpu);
        assert_eq!(Provider::parse("cuda").unwrap(), Provider::Cuda(0));
        assert_eq!(Provider::parse("cuda:2").unwrap(), Provider::Cuda(2));
        assert!(Provider::parse("gpu").unwrap_err().to_string().contains("unknown device"));
    }

    #[test]
    fn a_missing_model_names_its_path() {
        let err = OnnxModel::load(Path::new("/no/such/model.onnx"), Provider::Cpu, 1).err().unwrap();
        let msg = err.to_string();
        assert!(msg.contains("/no/such/model.onnx") && msg.contains("no such file"), "{msg}");
    }
}
