//! An animated glTF scene read for editing keys, and written back with the keys changed.
//!
//! **Sampling** follows the glTF 2.0 specification (§3.11 and Appendix C): a channel's key times
//! are strictly increasing; before the first key the first value holds, after the last the last.
//! Between keys `t_k ≤ t < t_{k+1}`, with `s = (t − t_k) / (t_{k+1} − t_k)`:
//! - `STEP`: `v_k`;
//! - `LINEAR`: `(1 − s) v_k + s v_{k+1}` for translation and scale, `slerp(q_k, q_{k+1}, s)`
//!   (shortest arc) for rotation;
//! - `CUBICSPLINE`: each key stores in-tangent `a_k`, value `v_k`, out-tangent `b_k`;
//!   `v(s) = (2s³ − 3s² + 1) v_k + Δ(s³ − 2s² + s) b_k + (−2s³ + 3s²) v_{k+1} + Δ(s³ − s²) a_{k+1}`
//!   with `Δ = t_{k+1} − t_k`; a rotation is normalised afterwards.
//!
//! Channels on morph weights are kept in the file but not sampled (they do not move joints).
//!
//! **Writing** changes only the rotation samplers it is given keys for: the new key times and
//! values go into new accessors appended to the end of the binary chunk, and the sampler is
//! pointed at them. Every other byte of the binary chunk stays where it was, and the JSON is the
//! file's own document with the two indices and the buffer length changed (serde_json keeps every
//! field, `extras` and extensions included; only the key order and whitespace of the text
//! change). A rotation channel that does not exist yet is added as a `STEP` sampler holding the
//! node's own rotation at the animation's first key time, the new value at the edited frames and
//! the node's own rotation again one frame later, so no other frame moves. The old accessors stay
//! in the file, unreferenced.
//!
//! Only `.glb` files whose buffer 0 is the binary chunk can be written back.

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3, Vec4};
use gltf::animation::{Interpolation, Property};

use crate::geometry::load;

/// Two key times closer than this (seconds) are one key.
pub const TIME_EPSILON: f32 = 1e-4;

/// Why an animated scene cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum AnimError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("invalid glTF in {path}: {message}")]
    Gltf { path: PathBuf, message: String },
    #[error("{path} has no animation")]
    NoAnimation { path: PathBuf },
    #[error("{path}: only a .glb whose buffer 0 is its binary chunk can be written back ({what})")]
    NotWritable { path: PathBuf, what: String },
}

/// A node's translation, rotation and scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: Vec3,
}

impl Trs {
    pub fn matrix(&self) -> Mat4 {
        Mat4::from_scale_rotation_translation(self.scale, self.rotation, self.translation)
    }
}

/// What a channel moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrsPath {
    Translation,
    Rotation,
    Scale,
}

/// How a sampler interpolates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interp {
    Step,
    Linear,
    CubicSpline,
}

/// One translation, rotation or scale channel, read.
#[derive(Clone, Debug, PartialEq)]
pub struct TrsChannel {
    /// Index of the channel in its animation, and of its sampler.
    pub channel: usize,
    pub sampler: usize,
    pub node: usize,
    pub path: TrsPath,
    pub interpolation: Interp,
    /// Key times, seconds, strictly increasing.
    pub times: Vec<f32>,
    /// Per key: the value (`CUBICSPLINE`: in-tangent, value, out-tangent, so 3 per key); a
    /// rotation as `(x, y, z, w)`, translation and scale in `xyz`.
    pub values: Vec<Vec4>,
}

impl TrsChannel {
    /// The key's value (not a tangent).
    pub fn key_value(&self, k: usize) -> Vec4 {
        match self.interpolation {
            Interp::CubicSpline => self.values[3 * k + 1],
            _ => self.values[k],
        }
    }

    /// The channel's value at time `t` (module docs).
    pub fn sample(&self, t: f32) -> Vec4 {
        let n = self.times.len();
        let rot = self.path == TrsPath::Rotation;
        let finish = |v: Vec4| if rot { v.normalize_or(Vec4::W) } else { v };
        if n == 0 {
            return Vec4::ZERO;
        }
        if t <= self.times[0] {
            return finish(self.key_value(0));
        }
        if t >= self.times[n - 1] {
            return finish(self.key_value(n - 1));
        }
        let k = self.times.partition_point(|&x| x <= t) - 1;
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let dt = t1 - t0;
        let s = ((t - t0) / dt).clamp(0.0, 1.0);
        match self.interpolation {
            Interp::Step => finish(self.values[k]),
            Interp::Linear if rot => Vec4::from(slerp_shortest(
                Quat::from_vec4(self.values[k]).normalize(),
                Quat::from_vec4(self.values[k + 1]).normalize(),
                s,
            )),
            Interp::Linear => self.values[k].lerp(self.values[k + 1], s),
            Interp::CubicSpline => {
                let (s2, s3) = (s * s, s * s * s);
                let v0 = self.values[3 * k + 1];
                let b0 = self.values[3 * k + 2];
                let a1 = self.values[3 * (k + 1)];
                let v1 = self.values[3 * (k + 1) + 1];
                finish(
                    (2.0 * s3 - 3.0 * s2 + 1.0) * v0
                        + dt * (s3 - 2.0 * s2 + s) * b0
                        + (-2.0 * s3 + 3.0 * s2) * v1
                        + dt * (s3 - s2) * a1,
                )
            }
        }
    }

    /// The key at time `t`, if the channel has one there.
    pub fn key_at(&self, t: f32) -> Option<usize> {
        self.times.iter().position(|&x| (x - t).abs() < TIME_EPSILON)
    }
}

/// Spherical interpolation along the shorter arc (the glTF specification's reference `slerp`).
pub fn slerp_shortest(a: Quat, b: Quat, s: f32) -> Quat {
    let mut d = a.dot(b);
    let b = if d < 0.0 {
        d = -d;
        -b
    } else {
        b
    };
    if d > 0.9995 {
        return Quat::from_vec4(Vec4::from(a).lerp(Vec4::from(b), s)).normalize();
    }
    let theta = d.acos();
    let sin = theta.sin();
    let (wa, wb) = (((1.0 - s) * theta).sin() / sin, (s * theta).sin() / sin);
    Quat::from_vec4(wa * Vec4::from(a) + wb * Vec4::from(b)).normalize()
}

/// An animated `.glb` / `.gltf` scene: the document as text for writing, the checked document,
/// the binary chunk and one animation's TRS channels.
#[derive(Debug)]
pub struct AnimatedScene {
    pub path: PathBuf,
    /// The whole file's bytes (the body model is loaded from them).
    pub bytes: Vec<u8>,
    /// The document as JSON, edited when keys are written.
    pub json: serde_json::Value,
    /// The GLB binary chunk.
    pub bin: Option<Vec<u8>>,
    /// Every node's own TRS and parent, and name (`node{i}` when unnamed).
    pub nodes: Vec<Trs>,
    pub parents: Vec<Option<usize>>,
    pub names: Vec<String>,
    /// Each node's mesh, when it has one.
    pub meshes: Vec<Option<usize>>,
    /// The animation read, its name and its channels.
    pub animation: usize,
    pub animation_name: String,
    /// How many animations the file has.
    pub animation_count: usize,
    pub channels: Vec<TrsChannel>,
}

impl AnimatedScene {
    /// Reads a scene file; `animation` picks one by index (default the first).
    pub fn load(path: &Path, animation: Option<usize>) -> Result<Self, AnimError> {
        let bytes = crate::input::regular_file(path)
            .and_then(|_| std::fs::read(path))
            .map_err(|source| AnimError::Io { path: path.to_owned(), source })?;
        Self::from_bytes(bytes, path, animation)
    }

    /// [`Self::load`] on bytes; external buffers are looked up beside `path`.
    pub fn from_bytes(bytes: Vec<u8>, path: &Path, animation: Option<usize>) -> Result<Self, AnimError> {
        let gerr = |message: String| AnimError::Gltf { path: path.to_owned(), message };
        let gltf = load::parse_gltf(&bytes).map_err(gerr)?;
        let doc = &gltf.document;
        let parents = load::gltf_node_parents(doc).map_err(gerr)?;
        let buffers = load::gltf_buffers(doc, path.parent(), gltf.blob.clone())
            .map_err(|e| gerr(format!("buffers: {e}")))?;
        let nodes: Vec<Trs> = doc
            .nodes()
            .map(|n| {
                let (t, r, s) = n.transform().decomposed();
                Trs {
                    translation: Vec3::from(t),
                    rotation: Quat::from_array(r).normalize(),
                    scale: Vec3::from(s),
                }
            })
            .collect();
        let names = doc
            .nodes()
            .map(|n| n.name().map(str::to_owned).unwrap_or_else(|| format!("node{}", n.index())))
            .collect();
        let meshes = doc.nodes().map(|n| n.mesh().map(|m| m.index())).collect();
        let index = animation.unwrap_or(0);
        let Some(anim) = doc.animations().nth(index) else {
            return Err(AnimError::NoAnimation { path: path.to_owned() });
        };
        let get = |b: gltf::Buffer<'_>| buffers.get(b.index()).map(|d| &d.0[..]);
        let mut channels = Vec::new();
        for (c, channel) in anim.channels().enumerate() {
            let what = format!("animation {index} channel {c}");
            let path_kind = match channel.target().property() {
                Property::Translation => TrsPath::Translation,
                Property::Rotation => TrsPath::Rotation,
                Property::Scale => TrsPath::Scale,
                Property::MorphTargetWeights => continue,
            };
            let sampler = channel.sampler();
            use gltf::accessor::{DataType, Dimensions};
            load::check_accessor(
                &sampler.input(),
                &buffers,
                &format!("{what} input"),
                Dimensions::Scalar,
                &[DataType::F32],
            )
            .map_err(gerr)?;
            let dims = if path_kind == TrsPath::Rotation { Dimensions::Vec4 } else { Dimensions::Vec3 };
            let types: &[DataType] = if path_kind == TrsPath::Rotation {
                &[DataType::F32, DataType::I8, DataType::U8, DataType::I16, DataType::U16]
            } else {
                &[DataType::F32]
            };
            load::check_accessor(&sampler.output(), &buffers, &format!("{what} output"), dims, types)
                .map_err(gerr)?;
            let reader = channel.reader(get);
            let times: Vec<f32> =
                reader.read_inputs().ok_or_else(|| gerr(format!("{what}: no key times")))?.collect();
            if times.iter().any(|t| !t.is_finite()) || times.windows(2).any(|w| w[1] <= w[0]) {
                return Err(gerr(format!("{what}: key times are not finite and strictly increasing")));
            }
            use gltf::animation::util::ReadOutputs;
            let values: Vec<Vec4> =
                match reader.read_outputs().ok_or_else(|| gerr(format!("{what}: no values")))? {
                    ReadOutputs::Translations(it) | ReadOutputs::Scales(it) => {
                        it.map(|v| Vec3::from(v).extend(0.0)).collect()
                    }
                    ReadOutputs::Rotations(r) => r.into_f32().map(Vec4::from).collect(),
                    ReadOutputs::MorphTargetWeights(_) => continue,
                };
            let interpolation = match sampler.interpolation() {
                Interpolation::Step => Interp::Step,
                Interpolation::Linear => Interp::Linear,
                Interpolation::CubicSpline => Interp::CubicSpline,
            };
            let per_key = if interpolation == Interp::CubicSpline { 3 } else { 1 };
            if values.len() != per_key * times.len() || times.is_empty() {
                return Err(gerr(format!(
                    "{what}: {} values for {} keys ({:?})",
                    values.len(),
                    times.len(),
                    interpolation
                )));
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(gerr(format!("{what}: a value is not finite")));
            }
            channels.push(TrsChannel {
                channel: c,
                sampler: sampler.index(),
                node: channel.target().node().index(),
                path: path_kind,
                interpolation,
                times,
                values,
            });
        }
        let json: serde_json::Value = match gltf.blob {
            Some(_) => {
                let glb = gltf::binary::Glb::from_slice(&bytes).map_err(|e| gerr(e.to_string()))?;
                serde_json::from_slice(&glb.json).map_err(|e| gerr(e.to_string()))?
            }
            None => serde_json::from_slice(&bytes).map_err(|e| gerr(e.to_string()))?,
        };
        Ok(Self {
            path: path.to_owned(),
            json,
            bin: gltf.blob,
            nodes,
            parents,
            names,
            meshes,
            animation: index,
            animation_name: anim.name().unwrap_or("").to_owned(),
            animation_count: doc.animations().len(),
            channels,
            bytes,
        })
    }

    /// Every node's TRS at time `t`.
    pub fn trs_at(&self, t: f32) -> Vec<Trs> {
        let mut trs = self.nodes.clone();
        for c in &self.channels {
            let v = c.sample(t);
            let n = &mut trs[c.node];
            match c.path {
                TrsPath::Translation => n.translation = v.truncate(),
                TrsPath::Rotation => n.rotation = Quat::from_vec4(v),
                TrsPath::Scale => n.scale = v.truncate(),
            }
        }
        trs
    }

    /// World matrices of every node for the given local TRS.
    pub fn world(&self, trs: &[Trs]) -> Vec<Mat4> {
        let n = trs.len();
        let mut world: Vec<Option<Mat4>> = vec![None; n];
        for start in 0..n {
            let mut chain = vec![start];
            while let Some(p) = self.parents[*chain.last().unwrap_or(&start)] {
                if world[p].is_some() {
                    break;
                }
                chain.push(p);
            }
            while let Some(k) = chain.pop() {
                if world[k].is_some() {
                    continue;
                }
                let parent = self.parents[k].and_then(|p| world[p]).unwrap_or(Mat4::IDENTITY);
                world[k] = Some(parent * trs[k].matrix());
            }
        }
        world.into_iter().map(|m| m.unwrap_or(Mat4::IDENTITY)).collect()
    }

    /// All key times of the channels on `nodes` (sorted, merged within [`TIME_EPSILON`]).
    pub fn key_times(&self, nodes: &[usize]) -> Vec<f32> {
        let mut t: Vec<f32> =
            self.channels.iter().filter(|c| nodes.contains(&c.node)).flat_map(|c| c.times.clone()).collect();
        t.sort_by(f32::total_cmp);
        t.dedup_by(|a, b| (*a - *b).abs() < TIME_EPSILON);
        t
    }

    /// First and last key time of the animation.
    pub fn time_range(&self) -> (f32, f32) {
        let lo = self.channels.iter().filter_map(|c| c.times.first()).copied().fold(f32::INFINITY, f32::min);
        let hi =
            self.channels.iter().filter_map(|c| c.times.last()).copied().fold(f32::NEG_INFINITY, f32::max);
        if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) }
    }

    /// The rotation channel of `node`.
    pub fn rotation_channel(&self, node: usize) -> Option<&TrsChannel> {
        self.channels.iter().find(|c| c.node == node && c.path == TrsPath::Rotation)
    }

    /// The channel of `node` moving `path`.
    pub fn channel_of(&self, node: usize, path: TrsPath) -> Option<&TrsChannel> {
        self.channels.iter().find(|c| c.node == node && c.path == path)
    }

    /// The GLB with `keys` written: per node, rotation keys `(time, local rotation)` (module
    /// docs); `frame_seconds` is one frame, for the closing key of a new channel. With
    /// `new_animation`, the edited rotation channels (the node's keys with the new ones) go into
    /// a new animation of that name instead, and the file's animations are left as they are.
    pub fn write_rotation_keys(
        &self,
        keys: &[(usize, Vec<(f32, Quat)>)],
        frame_seconds: f32,
        new_animation: Option<&str>,
    ) -> Result<Vec<u8>, AnimError> {
        let keys: Vec<(usize, Vec<(f32, Vec4)>)> =
            keys.iter().map(|(n, k)| (*n, k.iter().map(|(t, q)| (*t, Vec4::from(*q))).collect())).collect();
        self.write_keys(TrsPath::Rotation, &keys, frame_seconds, new_animation)
    }

    /// [`Self::write_rotation_keys`] for translation keys `(time, local translation)`.
    pub fn write_translation_keys(
        &self,
        keys: &[(usize, Vec<(f32, Vec3)>)],
        frame_seconds: f32,
    ) -> Result<Vec<u8>, AnimError> {
        let keys: Vec<(usize, Vec<(f32, Vec4)>)> =
            keys.iter().map(|(n, k)| (*n, k.iter().map(|(t, v)| (*t, v.extend(0.0))).collect())).collect();
        self.write_keys(TrsPath::Translation, &keys, frame_seconds, None)
    }

    /// Keys of one kind written (rotation: `xyzw`; translation and scale: `xyz`, `w` unused).
    fn write_keys(
        &self,
        path: TrsPath,
        keys: &[(usize, Vec<(f32, Vec4)>)],
        frame_seconds: f32,
        new_animation: Option<&str>,
    ) -> Result<Vec<u8>, AnimError> {
        let not = |what: &str| AnimError::NotWritable { path: self.path.clone(), what: what.to_owned() };
        let mut bin = self.bin.clone().ok_or_else(|| not("the file is not a .glb"))?;
        let mut json = self.json.clone();
        let has_uri = json.pointer("/buffers/0/uri").is_some();
        if has_uri {
            return Err(not("buffer 0 has a uri"));
        }
        let (t_first, _) = self.time_range();
        for (node, node_keys) in keys {
            if node_keys.is_empty() {
                continue;
            }
            let (times, values, interp, sampler) = match self.channel_of(*node, path) {
                Some(c) => {
                    let mut times = c.times.clone();
                    let mut values = c.values.clone();
                    for (t, v) in node_keys {
                        let v = *v;
                        match c.interpolation {
                            Interp::CubicSpline => {
                                match times.iter().position(|&x| (x - t).abs() < TIME_EPSILON) {
                                    Some(k) => values[3 * k + 1] = v,
                                    None => {
                                        let k = times.partition_point(|&x| x < *t);
                                        times.insert(k, *t);
                                        values.splice(3 * k..3 * k, [Vec4::ZERO, v, Vec4::ZERO]);
                                    }
                                }
                            }
                            _ => match times.iter().position(|&x| (x - t).abs() < TIME_EPSILON) {
                                Some(k) => values[k] = v,
                                None => {
                                    let k = times.partition_point(|&x| x < *t);
                                    times.insert(k, *t);
                                    values.insert(k, v);
                                }
                            },
                        }
                    }
                    (times, values, c.interpolation, Some(c.sampler))
                }
                None => {
                    let own = &self.nodes[*node];
                    let rest = match path {
                        TrsPath::Rotation => Vec4::from(own.rotation),
                        TrsPath::Translation => own.translation.extend(0.0),
                        TrsPath::Scale => own.scale.extend(0.0),
                    };
                    let mut map: Vec<(f32, Vec4)> = vec![(t_first, rest)];
                    for (t, _) in node_keys {
                        let close = *t + frame_seconds;
                        if !node_keys.iter().any(|(u, _)| (*u - close).abs() < TIME_EPSILON) {
                            map.push((close, rest));
                        }
                    }
                    for (t, v) in node_keys {
                        map.retain(|(u, _)| (*u - *t).abs() >= TIME_EPSILON);
                        map.push((*t, *v));
                    }
                    map.sort_by(|a, b| a.0.total_cmp(&b.0));
                    map.dedup_by(|a, b| (a.0 - b.0).abs() < TIME_EPSILON);
                    (map.iter().map(|x| x.0).collect(), map.iter().map(|x| x.1).collect(), Interp::Step, None)
                }
            };
            let input = push_accessor(
                &mut json,
                &mut bin,
                bytemuck::cast_slice(&times),
                times.len(),
                "SCALAR",
                Some(&times),
            );
            let output = match path {
                TrsPath::Rotation => push_accessor(
                    &mut json,
                    &mut bin,
                    bytemuck::cast_slice(&values),
                    values.len(),
                    "VEC4",
                    None,
                ),
                _ => {
                    let xyz: Vec<[f32; 3]> = values.iter().map(|v| v.truncate().to_array()).collect();
                    push_accessor(&mut json, &mut bin, bytemuck::cast_slice(&xyz), xyz.len(), "VEC3", None)
                }
            };
            let path_name = match path {
                TrsPath::Rotation => "rotation",
                TrsPath::Translation => "translation",
                TrsPath::Scale => "scale",
            };
            let interp_name = match interp {
                Interp::Step => "STEP",
                Interp::Linear => "LINEAR",
                Interp::CubicSpline => "CUBICSPLINE",
            };
            let target = match new_animation {
                Some(name) => {
                    let animations =
                        json["animations"].as_array_mut().ok_or_else(|| not("animations is not a list"))?;
                    if animations.len() == self.animation_count {
                        animations.push(serde_json::json!({"name": name, "channels": [], "samplers": []}));
                    }
                    animations.len() - 1
                }
                None => self.animation,
            };
            let anim = &mut json["animations"][target];
            match sampler.filter(|_| new_animation.is_none()) {
                Some(s) => {
                    anim["samplers"][s]["input"] = input.into();
                    anim["samplers"][s]["output"] = output.into();
                }
                None => {
                    let samplers =
                        anim["samplers"].as_array_mut().ok_or_else(|| not("animation without samplers"))?;
                    samplers.push(
                        serde_json::json!({"input": input, "output": output, "interpolation": interp_name}),
                    );
                    let s = samplers.len() - 1;
                    let channels =
                        anim["channels"].as_array_mut().ok_or_else(|| not("animation without channels"))?;
                    channels
                        .push(serde_json::json!({"sampler": s, "target": {"node": node, "path": path_name}}));
                }
            }
        }
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        json["buffers"][0]["byteLength"] = bin.len().into();
        let text = serde_json::to_vec(&json).map_err(|e| not(&e.to_string()))?;
        gltf::binary::Glb {
            header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
            json: text.into(),
            bin: Some(bin.into()),
        }
        .to_vec()
        .map_err(|e| not(&e.to_string()))
    }
}

/// Appends `bytes` as a buffer view and an f32 accessor; returns the accessor's index.
fn push_accessor(
    json: &mut serde_json::Value,
    bin: &mut Vec<u8>,
    bytes: &[u8],
    count: usize,
    type_: &str,
    bounds: Option<&[f32]>,
) -> usize {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let offset = bin.len();
    bin.extend_from_slice(bytes);
    if json.get("bufferViews").is_none() {
        json["bufferViews"] = serde_json::json!([]);
    }
    if json.get("accessors").is_none() {
        json["accessors"] = serde_json::json!([]);
    }
    let views = json["bufferViews"].as_array_mut().expect("bufferViews is an array");
    views.push(serde_json::json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()}));
    let view = views.len() - 1;
    let mut accessor =
        serde_json::json!({"bufferView": view, "componentType": 5126, "count": count, "type": type_});
    if let Some(b) = bounds {
        let lo = b.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = b.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        accessor["min"] = serde_json::json!([lo]);
        accessor["max"] = serde_json::json!([hi]);
    }
    let accessors = json["accessors"].as_array_mut().expect("accessors is an array");
    accessors.push(accessor);
    accessors.len() - 1
}

/// A scene's skinned character as a body model, with what turns the rig's node rotations into
/// the model's pose and back.
///
/// The model's rest pose is the file's node pose (`body::gltf_skin`) with world-aligned joint
/// frames. With `B_m` the rest world rotation of joint `m`'s node and `W_m(t)` its world rotation
/// at time `t`, the model's global joint rotation is `G_m = W_m B_mᵀ` and its local one
/// `R_m = G_pᵀ G_m` (`p` the model parent; the root: `G_m`, translation `w_m(t) − J_m`). Back:
/// `W'_m = G'_m B_m` from the forward kinematics of the new pose, and the node's local rotation
/// is `W'_qᵀ W'_m` with `q` the node's parent (its new world rotation when it is a joint, else its
/// animated one). The rig's own joint frames are thus kept: only node rotations change.
#[derive(Clone, Debug)]
pub struct RigBinding {
    pub model: crate::body::BodyModel,
    pub check: crate::body::RigCheck,
    /// The node of each model joint.
    pub joint_nodes: Vec<usize>,
    /// `B_m`: the rest world rotation of each model joint's node.
    pub bind_rotations: Vec<Quat>,
}

impl RigBinding {
    /// The first skinned mesh of `scene`, mapped under `choice`.
    pub fn new(
        scene: &AnimatedScene,
        choice: &crate::body::MapChoice,
    ) -> Result<Self, crate::body::BodyError> {
        let (model, report, check) = crate::body::gltf_skin::gltf_skin_from_slice_mapped(
            &scene.bytes,
            &scene.path,
            scene.path.parent(),
            choice,
        )?;
        let world = scene.world(&scene.nodes);
        let bind_rotations = report
            .joint_nodes
            .iter()
            .map(|&n| world[n].to_scale_rotation_translation().1.normalize())
            .collect();
        Ok(Self { model, check, joint_nodes: report.joint_nodes, bind_rotations })
    }

    /// The model's pose for the nodes' local TRS `trs` (one time of the animation).
    pub fn pose(&self, scene: &AnimatedScene, trs: &[Trs]) -> crate::body::BodyPose {
        let world = scene.world(trs);
        let global: Vec<Quat> = self
            .joint_nodes
            .iter()
            .zip(&self.bind_rotations)
            .map(|(&n, b)| (world[n].to_scale_rotation_translation().1 * b.inverse()).normalize())
            .collect();
        let mut pose = crate::body::BodyPose::rest(&self.model);
        for (m, g) in global.iter().enumerate() {
            let local = match self.model.parents[m] {
                Some(p) => global[p].inverse() * *g,
                None => {
                    pose.translation =
                        world[self.joint_nodes[m]].w_axis.truncate() - self.model.rest_joints[m];
                    *g
                }
            };
            pose.rotations[m] = local.normalize().to_scaled_axis();
        }
        pose
    }

    /// Each model joint's node-local rotation that reproduces `pose`, given the animated TRS
    /// `trs` of the same time for the nodes that are no joints.
    pub fn node_rotations(
        &self,
        scene: &AnimatedScene,
        trs: &[Trs],
        pose: &crate::body::BodyPose,
    ) -> Vec<Quat> {
        let world = scene.world(trs);
        let skel = self.model.forward(pose);
        let new_world: Vec<Quat> = (0..self.model.num_joints())
            .map(|m| {
                (Quat::from_mat3a(&skel.world_from_joint[m].matrix3) * self.bind_rotations[m]).normalize()
            })
            .collect();
        let mut joint_of_node = vec![None; scene.nodes.len()];
        for (m, &n) in self.joint_nodes.iter().enumerate() {
            joint_of_node[n] = Some(m);
        }
        // A joint whose rotation and every model ancestor's equal the animated pose's has, in
        // exact arithmetic, the node rotation it had: that one is written back as it was, not
        // recomposed through f32 bind rotations (which moves it by a few 1e-7).
        let animated = self.pose(scene, trs);
        let same: Vec<bool> = pose.rotations.iter().zip(&animated.rotations).map(|(a, b)| a == b).collect();
        let unchanged: Vec<bool> = (0..self.model.num_joints())
            .map(|m| {
                let mut j = Some(m);
                let mut steps = 0;
                while let Some(k) = j {
                    if !same[k] || steps > same.len() {
                        return false;
                    }
                    j = self.model.parents[k];
                    steps += 1;
                }
                true
            })
            .collect();
        self.joint_nodes
            .iter()
            .enumerate()
            .map(|(m, &n)| {
                if unchanged[m] {
                    return trs[n].rotation;
                }
                let parent = match scene.parents[n] {
                    Some(q) => match joint_of_node[q] {
                        Some(pm) => new_world[pm],
                        None => world[q].to_scale_rotation_translation().1,
                    },
                    None => Quat::IDENTITY,
                };
                let local = (parent.inverse() * new_world[m]).normalize();
                // The sign the file had, so an unchanged key is the same four numbers.
                if local.dot(trs[n].rotation) < 0.0 { -local } else { local }
            })
            .collect()
    }
}

impl AnimatedScene {
    /// The triangles of node `node`'s mesh in the node's own frame (all triangle primitives).
    pub fn node_mesh(&self, node: usize) -> Result<crate::geometry::TriMesh, AnimError> {
        use gltf::accessor::Dimensions;
        use load::accessor_types as types;
        let gerr = |message: String| AnimError::Gltf { path: self.path.clone(), message };
        let gltf = load::parse_gltf(&self.bytes).map_err(gerr)?;
        let buffers = load::gltf_buffers(&gltf.document, self.path.parent(), gltf.blob.clone())
            .map_err(|e| gerr(format!("buffers: {e}")))?;
        let get = |b: gltf::Buffer<'_>| buffers.get(b.index()).map(|d| &d.0[..]);
        let name = &self.names[node];
        let Some(mesh) = gltf.document.nodes().nth(node).and_then(|n| n.mesh()) else {
            return Err(gerr(format!("node {name:?} has no mesh")));
        };
        let mut positions: Vec<Vec3> = Vec::new();
        let mut triangles = Vec::new();
        for prim in mesh.primitives().filter(|p| p.mode() == gltf::mesh::Mode::Triangles) {
            let what = format!("node {name:?} POSITION");
            match prim.get(&gltf::Semantic::Positions) {
                Some(a) => load::check_accessor(&a, &buffers, &what, Dimensions::Vec3, types::POSITION)
                    .map_err(gerr)?,
                None => continue,
            }
            if let Some(a) = prim.indices() {
                load::check_accessor(
                    &a,
                    &buffers,
                    &format!("node {name:?} indices"),
                    Dimensions::Scalar,
                    types::INDEX,
                )
                .map_err(gerr)?;
            }
            let reader = prim.reader(get);
            let base = positions.len() as u32;
            let p: Vec<Vec3> = reader.read_positions().into_iter().flatten().map(Vec3::from).collect();
            let n = p.len() as u32;
            let idx: Vec<u32> = match reader.read_indices() {
                Some(ix) => ix.into_u32().collect(),
                None => (0..n).collect(),
            };
            if idx.iter().any(|&i| i >= n) || !idx.len().is_multiple_of(3) {
                return Err(gerr(format!("node {name:?}: indices past its vertices or not in triangles")));
            }
            positions.extend(p);
            triangles.extend(idx.chunks_exact(3).map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        }
        if triangles.is_empty() {
            return Err(gerr(format!("node {name:?}'s mesh has no triangles")));
        }
        Ok(crate::geometry::TriMesh::new(positions, triangles))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::test_rig::{RigSpec, rig_glb};
    use crate::body::{Finger, HandJoint, Joint, MapChoice, NamePreset, Side};

    fn channel(interpolation: Interp, times: Vec<f32>, values: Vec<Vec4>) -> TrsChannel {
        TrsChannel { channel: 0, sampler: 0, node: 0, path: TrsPath::Rotation, interpolation, times, values }
    }

    #[test]
    fn sampling_follows_the_gltf_definitions() {
        let a = Quat::from_rotation_z(0.2);
        let b = Quat::from_rotation_z(1.0);
        let (va, vb) = (Vec4::from(a), Vec4::from(b));
        let step = channel(Interp::Step, vec![1.0, 2.0], vec![va, vb]);
        assert_eq!(step.sample(0.0), va);
        assert_eq!(step.sample(1.99), va);
        assert_eq!(step.sample(2.0), vb);
        assert_eq!(step.sample(5.0), vb);
        let linear = channel(Interp::Linear, vec![1.0, 2.0], vec![va, vb]);
        // Slerp: the angle about z moves uniformly.
        let q = Quat::from_vec4(linear.sample(1.25));
        assert!(q.abs_diff_eq(Quat::from_rotation_z(0.4), 1e-6), "{q:?}");
        // The shortest arc: −b is the same rotation.
        let flipped = channel(Interp::Linear, vec![1.0, 2.0], vec![va, -vb]);
        let q = Quat::from_vec4(flipped.sample(1.5));
        assert!(q.abs_diff_eq(Quat::from_rotation_z(0.6), 1e-6), "{q:?}");
        // Cubic spline with zero tangents at the midpoint: the mean of the values, normalised;
        // with tangents, the Hermite curve (translation: exact).
        let cubic = channel(
            Interp::CubicSpline,
            vec![1.0, 2.0],
            vec![Vec4::ZERO, va, Vec4::ZERO, Vec4::ZERO, vb, Vec4::ZERO],
        );
        let q = Quat::from_vec4(cubic.sample(1.5));
        assert!(q.abs_diff_eq(Quat::from_vec4(((va + vb) * 0.5).normalize()), 1e-6));
        let mut t = channel(
            Interp::CubicSpline,
            vec![0.0, 2.0],
            vec![Vec4::ZERO, Vec4::ZERO, Vec4::X, Vec4::X, Vec4::new(2.0, 0.0, 0.0, 0.0), Vec4::ZERO],
        );
        t.path = TrsPath::Translation;
        // s = 0.5, Δ = 2: 0.5·0 + 2·(0.125 − 0.5 + 0.5)·1 + 0.5·2 + 2·(0.125 − 0.25)·1 = 1.0.
        assert!((t.sample(1.0).x - 1.0).abs() < 1e-6);
        assert_eq!(t.key_value(1).x, 2.0);
    }

    /// A Mixamo rig with its own joint frames, a LINEAR rotation channel on the right index
    /// finger's joints, a STEP one on the right wrist and a CUBICSPLINE one on the left thumb.
    fn animated_rig() -> Vec<u8> {
        let spec = RigSpec { oriented: true, ..Default::default() };
        let glb = rig_glb(&|j| format!("mixamorig:{}", NamePreset::Mixamo.joint_name(j)), &spec);
        let scene = AnimatedScene::from_bytes_unanimated(glb);
        let node = |j: Joint| {
            scene
                .names
                .iter()
                .position(|n| *n == format!("mixamorig:{}", NamePreset::Mixamo.joint_name(j)))
                .unwrap()
        };
        let mut anims = Vec::new();
        let bend = |k: usize, a: f32| Quat::from_rotation_x(a + 0.1 * k as f32);
        for level in 1..=3 {
            let n = node(Joint::Hand(HandJoint { side: Side::Right, finger: Finger::Index, level }));
            let r = scene.nodes[n].rotation;
            anims.push((
                n,
                "LINEAR",
                vec![0.0, 5.0 / 24.0, 10.0 / 24.0],
                (0..3).map(|k| Vec4::from(r * bend(k, 0.2))).collect::<Vec<_>>(),
            ));
        }
        let n = node(Joint::Wrist(Side::Right));
        let r = scene.nodes[n].rotation;
        anims.push((n, "STEP", vec![0.0, 5.0 / 24.0], vec![Vec4::from(r), Vec4::from(r * bend(1, 0.3))]));
        let n = node(Joint::Hand(HandJoint { side: Side::Left, finger: Finger::Thumb, level: 2 }));
        let r = scene.nodes[n].rotation;
        anims.push((
            n,
            "CUBICSPLINE",
            vec![0.0, 10.0 / 24.0],
            vec![Vec4::ZERO, Vec4::from(r), Vec4::ZERO, Vec4::ZERO, Vec4::from(r * bend(2, 0.1)), Vec4::ZERO],
        ));
        with_animation(&scene, &anims)
    }

    /// `scene` with one animation of rotation channels `(node, interpolation, times, values)`.
    fn with_animation(scene: &AnimatedScene, channels: &[(usize, &str, Vec<f32>, Vec<Vec4>)]) -> Vec<u8> {
        let mut json = scene.json.clone();
        let mut bin = scene.bin.clone().unwrap();
        let mut samplers = Vec::new();
        let mut chans = Vec::new();
        for (k, (node, interp, times, values)) in channels.iter().enumerate() {
            let input = push_accessor(
                &mut json,
                &mut bin,
                bytemuck::cast_slice(times),
                times.len(),
                "SCALAR",
                Some(times),
            );
            let output =
                push_accessor(&mut json, &mut bin, bytemuck::cast_slice(values), values.len(), "VEC4", None);
            samplers.push(serde_json::json!({"input": input, "output": output, "interpolation": interp}));
            chans.push(serde_json::json!({"sampler": k, "target": {"node": node, "path": "rotation"}}));
        }
        json["animations"] = serde_json::json!([{"name": "take", "channels": chans, "samplers": samplers}]);
        json["buffers"][0]["byteLength"] = bin.len().into();
        gltf::binary::Glb {
            header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
            json: serde_json::to_vec(&json).unwrap().into(),
            bin: Some(bin.into()),
        }
        .to_vec()
        .unwrap()
    }

    impl AnimatedScene {
        /// A scene without animation, for building one in tests.
        fn from_bytes_unanimated(glb: Vec<u8>) -> Self {
            let g = gltf::binary::Glb::from_slice(&glb).unwrap();
            let mut json: serde_json::Value = serde_json::from_slice(&g.json).unwrap();
            let bin = g.bin.unwrap().into_owned();
            json["animations"] = serde_json::json!([{"channels": [], "samplers": []}]);
            let bytes = gltf::binary::Glb {
                header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
                json: serde_json::to_vec(&json).unwrap().into(),
                bin: Some(bin.into()),
            }
            .to_vec()
            .unwrap();
            Self::from_bytes(bytes, Path::new("rig.glb"), None).unwrap()
        }
    }

    #[test]
    fn the_pose_round_trips_through_the_rigs_own_joint_frames() {
        let glb = animated_rig();
        let scene = AnimatedScene::from_bytes(glb, Path::new("rig.glb"), None).unwrap();
        assert_eq!(scene.channels.len(), 5);
        let rig = RigBinding::new(&scene, &MapChoice::Auto).unwrap();
        assert_eq!(rig.check.map, "mixamo");
        // Oriented joint frames: the bind rotations are not the identity.
        assert!(rig.bind_rotations.iter().all(|b| b.angle_between(Quat::IDENTITY) > 0.1));
        for frame in [0.0, 2.5, 5.0, 7.0, 10.0] {
            let t = frame / 24.0;
            let trs = scene.trs_at(t);
            let pose = rig.pose(&scene, &trs);
            let back = rig.node_rotations(&scene, &trs, &pose);
            for (m, &n) in rig.joint_nodes.iter().enumerate() {
                let d = (Vec4::from(back[m]) - Vec4::from(trs[n].rotation)).abs().max_element();
                assert!(d < 1e-6, "frame {frame} joint {}: {d}", rig.model.joint_names[m]);
            }
            // The model's posed joints are the file's animated joint positions.
            let skel = rig.model.forward(&pose);
            let world = scene.world(&trs);
            for (m, &n) in rig.joint_nodes.iter().enumerate() {
                let p = skel.world_from_joint[m].translation;
                assert!((Vec3::from(p) - world[n].w_axis.truncate()).length() < 1e-5);
            }
        }
        // The index finger bends at frame 5 in the model's pose: the animation is read.
        let pose = rig.pose(&scene, &scene.trs_at(5.0 / 24.0));
        let j =
            rig.model.joint(Joint::Hand(HandJoint { side: Side::Right, finger: Finger::Index, level: 2 }));
        assert!((pose.rotations[j].length() - 0.3).abs() < 1e-4, "{}", pose.rotations[j].length());
    }

    #[test]
    fn writing_keys_changes_only_those_keys() {
        let glb = animated_rig();
        let scene = AnimatedScene::from_bytes(glb.clone(), Path::new("rig.glb"), None).unwrap();
        // No edit: every key and the binary chunk's old bytes are kept.
        let same = scene.write_rotation_keys(&[], 1.0 / 24.0, None).unwrap();
        let again = AnimatedScene::from_bytes(same, Path::new("rig.glb"), None).unwrap();
        assert_eq!(again.channels, scene.channels);
        let edit = Quat::from_rotation_y(0.5);
        let idx1 = scene.channels[0].node;
        let free = scene.names.iter().position(|n| n == "mixamorig:LeftHandMiddle2").unwrap();
        let t = 5.0 / 24.0;
        let out = scene
            .write_rotation_keys(&[(idx1, vec![(t, edit)]), (free, vec![(t, edit)])], 1.0 / 24.0, None)
            .unwrap();
        let fixed = AnimatedScene::from_bytes(out, Path::new("rig.glb"), None).unwrap();
        let bin = scene.bin.as_ref().unwrap();
        assert_eq!(&fixed.bin.as_ref().unwrap()[..bin.len()], &bin[..]);
        assert!(Quat::from_vec4(fixed.rotation_channel(idx1).unwrap().sample(t)).abs_diff_eq(edit, 1e-7));
        for c in &scene.channels {
            let f = fixed.channels.iter().find(|d| d.node == c.node && d.path == c.path).unwrap();
            for (k, &time) in c.times.iter().enumerate() {
                if c.node == idx1 && (time - t).abs() < TIME_EPSILON {
                    continue;
                }
                assert_eq!(f.sample(time), c.key_value(k).normalize(), "node {} key {k}", c.node);
            }
        }
        // As a new animation: the file's own one untouched, the new one holding the edits.
        let out = scene
            .write_rotation_keys(&[(idx1, vec![(t, edit)]), (free, vec![(t, edit)])], 1.0 / 24.0, Some("fix"))
            .unwrap();
        let kept = AnimatedScene::from_bytes(out.clone(), Path::new("rig.glb"), None).unwrap();
        assert_eq!(kept.channels, scene.channels);
        let layer = AnimatedScene::from_bytes(out, Path::new("rig.glb"), Some(1)).unwrap();
        assert_eq!((layer.animation_name.as_str(), layer.channels.len()), ("fix", 2));
        let c = layer.rotation_channel(idx1).unwrap();
        assert!(Quat::from_vec4(c.sample(t)).abs_diff_eq(edit, 1e-7));
        assert_eq!(c.sample(0.0), scene.channels[0].key_value(0).normalize());
        // A node without a channel: the new value at its frame only.
        let g = fixed.rotation_channel(free).unwrap();
        assert!(Quat::from_vec4(g.sample(t)).abs_diff_eq(edit, 1e-7));
        for frame in [0.0, 4.0, 6.0, 10.0] {
            assert_eq!(Quat::from_vec4(g.sample(frame / 24.0)), scene.nodes[free].rotation);
        }
    }

    #[test]
    fn a_new_pose_written_in_the_rigs_frames_reads_back_as_that_pose() {
        let glb = animated_rig();
        let scene = AnimatedScene::from_bytes(glb, Path::new("rig.glb"), None).unwrap();
        let rig = RigBinding::new(&scene, &MapChoice::Auto).unwrap();
        let t = 7.0 / 24.0;
        let trs = scene.trs_at(t);
        let mut pose = rig.pose(&scene, &trs);
        // Bend the right hand's fingers and turn its wrist, in the model's (SMPL-H) layout.
        let mut edited = Vec::new();
        for (k, joint) in
            std::iter::once(Joint::Wrist(Side::Right)).chain(Joint::hand(Side::Right)).enumerate()
        {
            let m = rig.model.joint(joint);
            pose.rotations[m] += Vec3::new(0.05 * k as f32, -0.1, 0.02);
            edited.push(m);
        }
        let rotations = rig.node_rotations(&scene, &trs, &pose);
        let keys: Vec<(usize, Vec<(f32, Quat)>)> =
            edited.iter().map(|&m| (rig.joint_nodes[m], vec![(t, rotations[m])])).collect();
        let out = scene.write_rotation_keys(&keys, 1.0 / 24.0, None).unwrap();
        let back = AnimatedScene::from_bytes(out, Path::new("rig.glb"), None).unwrap();
        let rig_back = RigBinding::new(&back, &MapChoice::Auto).unwrap();
        let read = rig_back.pose(&back, &back.trs_at(t));
        let (want, got) = (rig.model.forward(&pose), rig.model.forward(&read));
        for m in 0..rig.model.num_joints() {
            let d = Vec3::from(want.world_from_joint[m].translation - got.world_from_joint[m].translation)
                .length();
            assert!(d < 1e-5, "{}: {d}", rig.model.joint_names[m]);
            let (a, b) = (
                Quat::from_mat3a(&want.world_from_joint[m].matrix3),
                Quat::from_mat3a(&got.world_from_joint[m].matrix3),
            );
            assert!(a.abs_diff_eq(b, 2e-5) || a.abs_diff_eq(-b, 2e-5), "{}", rig.model.joint_names[m]);
        }
        // Written in the rig's own frames: the node rotations are not the model's local ones.
        let m = edited[3];
        let model_local = Quat::from_scaled_axis(pose.rotations[m]);
        assert!(rotations[m].angle_between(model_local) > 0.05);
        // The skeleton is the file's: the nodes' own TRS did not change.
        assert_eq!(back.nodes, scene.nodes);
    }
}
