//! Writing a dataset to disk in the EgoPAT3D-DT layout the USST and MADiff
//! loaders read — pickled trajectories, odometry and motion-feature `.npy`
//! files, JPEG frames — and `synth_manifest.json` last.

use crate::error::SynthError;
use crate::layout::ClipPaths;
use crate::manifest::{write_via_rename, Manifest, ManifestClip};
use crate::{SynthClip, SynthConfig, World};
use madiff_data::{npy, pickle, ArrayData, NdArray, Value};
use rayon::prelude::*;
use std::path::Path;

/// JPEG quality of the frames.
const JPEG_QUALITY: u8 = 90;

/// Generate `cfg`'s clips and write them under `dir`; returns the manifest (also written as
/// `dir/synth_manifest.json`, atomically, after every clip file).
pub fn write_dataset(dir: &Path, cfg: &SynthConfig) -> Result<Manifest, SynthError> {
    write_dataset_with_progress(dir, cfg, &|| {})
}

/// [`write_dataset`], calling `on_clip` after each clip is written (from worker threads).
/// Clips are generated and written in parallel and dropped once on disk, so memory stays
/// bounded by the number of threads.
pub fn write_dataset_with_progress(
    dir: &Path,
    cfg: &SynthConfig,
    on_clip: &(dyn Fn() + Sync),
) -> Result<Manifest, SynthError> {
    let world = World::new(cfg)?;
    std::fs::create_dir_all(dir).map_err(|source| SynthError::Io { path: dir.to_path_buf(), source })?;
    let clips = world
        .slots()
        .par_iter()
        .map(|slot| {
            let clip = world.clip(slot);
            write_clip(dir, &clip)?;
            on_clip();
            Ok(ManifestClip::of(&clip))
        })
        .collect::<Result<Vec<_>, SynthError>>()?;
    let manifest = Manifest {
        frame_size: [cfg.width, cfg.height],
        fps: cfg.fps,
        seed: cfg.seed,
        low_texture: cfg.low_texture,
        world: cfg.ego.map(|_| crate::WorldPreset::Egocentric),
        ego: cfg.ego,
        clips,
    };
    manifest.write(&dir.join("synth_manifest.json"))?;
    Ok(manifest)
}

fn data_err(path: &Path) -> impl Fn(madiff_data::DataError) -> SynthError + '_ {
    move |e| SynthError::Data { path: path.to_path_buf(), message: e.to_string() }
}

fn mkdirs(path: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(path).map_err(|source| SynthError::Io { path: path.to_path_buf(), source })
}

fn array(path: &Path, shape: Vec<usize>, data: ArrayData) -> Result<NdArray, SynthError> {
    NdArray::new(shape, data).map_err(|message| SynthError::Data { path: path.to_path_buf(), message })
}

/// Write one clip's files: trajectory pickle, odometry, motion features and JPEG frames.
pub fn write_clip(root: &Path, clip: &SynthClip) -> Result<(), SynthError> {
    let paths = ClipPaths::new(root, clip.scene, &clip.record, &clip.name);
    let n = clip.frames.len();
    if clip.hands_local.iter().flatten().chain(clip.traj3d.iter().flatten()).any(|v| !v.is_finite()) {
        return Err(SynthError::Clip { clip: clip.id.clone(), message: "non-finite hand position".into() });
    }
    for p in [&paths.trajectory, &paths.odometry, &paths.motion] {
        mkdirs(p.parent().unwrap_or(root))?;
    }
    mkdirs(&paths.frames_dir)?;

    // trajectory_repair pickle: {traj2d: (T,2) f32 local px, traj3d: (T,3) f64 m, num_preserve}.
    let p = &paths.trajectory;
    let traj2d: Vec<f32> = clip.hands_local.iter().flat_map(|q| [q[0] as f32, q[1] as f32]).collect();
    let traj3d: Vec<f64> = clip.traj3d.iter().flatten().copied().collect();
    let value = Value::Dict(vec![
        (Value::Str("traj2d".into()), Value::Array(array(p, vec![n, 2], ArrayData::F32(traj2d))?)),
        (Value::Str("traj3d".into()), Value::Array(array(p, vec![n, 3], ArrayData::F64(traj3d))?)),
        (Value::Str("num_preserve".into()), Value::Int(n as i64)),
    ]);
    pickle::write(p, &value).map_err(data_err(p))?;

    let p = &paths.odometry;
    let odo: Vec<f64> = clip.odometry.iter().flatten().flatten().copied().collect();
    npy::write(p, &array(p, vec![n, 4, 4], ArrayData::F64(odo))?).map_err(data_err(p))?;

    let p = &paths.motion;
    let hom: Vec<f64> = clip.homographies.iter().flatten().flatten().copied().collect();
    npy::write(p, &array(p, vec![n, 3, 3], ArrayData::F64(hom))?).map_err(data_err(p))?;

    for (i, frame) in clip.frames.iter().enumerate() {
        let path = paths.frame(i);
        let mut bytes = Vec::with_capacity(frame.len() / 4);
        let (w, h) = (u16::try_from(frame.width()), u16::try_from(frame.height()));
        let (Ok(w), Ok(h)) = (w, h) else {
            return Err(SynthError::Clip {
                clip: clip.id.clone(),
                message: format!("frame {}x{} too large for JPEG", frame.width(), frame.height()),
            });
        };
        jpeg_encoder::Encoder::new(&mut bytes, JPEG_QUALITY)
            .encode(frame.as_raw(), w, h, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| SynthError::Jpeg { path: path.clone(), message: e.to_string() })?;
        write_via_rename(&path, &bytes, false)?;
    }
    Ok(())
}
