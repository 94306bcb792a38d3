//! Which rig joint is which SMPL-H joint: built-in name presets, a user map in JSON, and the
//! check `grasphoi rig-check` prints.
//!
//! A rig's joints are matched by name. The presets cover the rigs artists have:
//!
//! | preset | left wrist | left index 1 / 2 / 3 | left index tip | notes |
//! |---|---|---|---|---|
//! | `makehuman` (also `ue4`) | `hand_l` | `index_01_l` … `index_03_l` | `index_tip_l` | MPFB2 game-engine rig, the UE4 mannequin |
//! | `mixamo` | `mixamorig:LeftHand` | `mixamorig:LeftHandIndex1` … `3` | `mixamorig:LeftHandIndex4` | any `mixamorig…:` prefix, or none |
//! | `rigify` | `DEF-hand.L` | `DEF-f_index.01.L` … `.03.L` | none | deform bones; `DEF-thumb.01.L` for the thumb |
//! | `smplh` | `left_wrist` | `left_index1` … `left_index3` | none | SMPL-H's own names |
//!
//! Body joints follow the same patterns: Mixamo `Hips`, `Spine`, `Spine1`, `Spine2`, `Neck`,
//! `Head`, `LeftUpLeg`, `LeftLeg`, `LeftFoot`, `LeftToeBase`, `LeftShoulder`, `LeftArm`,
//! `LeftForeArm`; Rigify `DEF-spine` (pelvis), `DEF-spine.001`–`.003` (spine 1–3),
//! `DEF-spine.004` (neck), `DEF-spine.006` (head), `DEF-thigh.L`, `DEF-shin.L`, `DEF-foot.L`,
//! `DEF-toe.L`, `DEF-shoulder.L`, `DEF-upper_arm.L`, `DEF-forearm.L`. Twist and palm bones
//! (`DEF-upper_arm.L.001`, `DEF-palm.01.L`) map to nothing and stay in the tree at zero rotation.
//!
//! Presets match case-insensitively, so a rig holding two names that differ only in case (or,
//! for Mixamo, in the prefix: `mixamorig:LeftHand` and `mixamorig1:LeftHand`) makes that SMPL-H
//! joint **ambiguous**: the check names both and the loader refuses the rig. Without `--map` the
//! preset matching the most skin joints is taken (ties: the order above).
//!
//! A **user map** is a JSON object from SMPL-H joint names (and `left_index_tip`-style tip names)
//! to the rig's node names, matched exactly: `{"left_wrist": "Hand_L", "left_index1": "Idx1_L"}`.
//! A key that is no SMPL-H name, or a rig name the file does not hold, is an error naming it.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::gltf_skin::SkinNameMap;
use super::layout::{Finger, Joint, Side};

/// A built-in naming convention.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NamePreset {
    /// MakeHuman's MPFB2 game-engine rig and the UE4 mannequin: `hand_l`, `index_01_l`.
    MakeHuman,
    /// Adobe Mixamo: `mixamorig:LeftHandIndex1`.
    Mixamo,
    /// Blender Rigify's deform bones: `DEF-f_index.01.L`.
    Rigify,
    /// SMPL-H's joint names: `left_index1`.
    Smplh,
}

impl NamePreset {
    /// Every preset, in auto-detection tie order.
    pub const ALL: [NamePreset; 4] = [Self::MakeHuman, Self::Mixamo, Self::Rigify, Self::Smplh];

    /// The name `--map` takes.
    pub const fn name(self) -> &'static str {
        match self {
            Self::MakeHuman => "makehuman",
            Self::Mixamo => "mixamo",
            Self::Rigify => "rigify",
            Self::Smplh => "smplh",
        }
    }

    /// The preset `--map NAME` names (`ue4` is `makehuman`), case-insensitive.
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "makehuman" | "ue4" | "mpfb" => Some(Self::MakeHuman),
            "mixamo" => Some(Self::Mixamo),
            "rigify" => Some(Self::Rigify),
            "smplh" | "smpl-h" | "smpl_h" => Some(Self::Smplh),
            _ => None,
        }
    }

    /// The preset's spelling of `joint`, before case folding (Mixamo without its prefix).
    pub fn joint_name(self, joint: Joint) -> String {
        use Joint::*;
        match self {
            Self::Smplh => joint.name().to_owned(),
            Self::MakeHuman => {
                let s = |side: Side| if side == Side::Left { "l" } else { "r" };
                match joint {
                    Pelvis => "pelvis".into(),
                    Spine1 => "spine_01".into(),
                    Spine2 => "spine_02".into(),
                    Spine3 => "spine_03".into(),
                    Neck => "neck_01".into(),
                    Head => "head".into(),
                    Hip(x) => format!("thigh_{}", s(x)),
                    Knee(x) => format!("calf_{}", s(x)),
                    Ankle(x) => format!("foot_{}", s(x)),
                    Foot(x) => format!("ball_{}", s(x)),
                    Collar(x) => format!("clavicle_{}", s(x)),
                    Shoulder(x) => format!("upperarm_{}", s(x)),
                    Elbow(x) => format!("lowerarm_{}", s(x)),
                    Wrist(x) => format!("hand_{}", s(x)),
                    Hand(h) => format!("{}_0{}_{}", h.finger.name(), h.level, s(h.side)),
                }
            }
            Self::Mixamo => {
                let s = |side: Side| if side == Side::Left { "Left" } else { "Right" };
                match joint {
                    Pelvis => "Hips".into(),
                    Spine1 => "Spine".into(),
                    Spine2 => "Spine1".into(),
                    Spine3 => "Spine2".into(),
                    Neck => "Neck".into(),
                    Head => "Head".into(),
                    Hip(x) => format!("{}UpLeg", s(x)),
                    Knee(x) => format!("{}Leg", s(x)),
                    Ankle(x) => format!("{}Foot", s(x)),
                    Foot(x) => format!("{}ToeBase", s(x)),
                    Collar(x) => format!("{}Shoulder", s(x)),
                    Shoulder(x) => format!("{}Arm", s(x)),
                    Elbow(x) => format!("{}ForeArm", s(x)),
                    Wrist(x) => format!("{}Hand", s(x)),
                    Hand(h) => format!("{}Hand{}{}", s(h.side), mixamo_finger(h.finger), h.level),
                }
            }
            Self::Rigify => {
                let s = |side: Side| if side == Side::Left { "L" } else { "R" };
                match joint {
                    Pelvis => "DEF-spine".into(),
                    Spine1 => "DEF-spine.001".into(),
                    Spine2 => "DEF-spine.002".into(),
                    Spine3 => "DEF-spine.003".into(),
                    Neck => "DEF-spine.004".into(),
                    Head => "DEF-spine.006".into(),
                    Hip(x) => format!("DEF-thigh.{}", s(x)),
                    Knee(x) => format!("DEF-shin.{}", s(x)),
                    Ankle(x) => format!("DEF-foot.{}", s(x)),
                    Foot(x) => format!("DEF-toe.{}", s(x)),
                    Collar(x) => format!("DEF-shoulder.{}", s(x)),
                    Shoulder(x) => format!("DEF-upper_arm.{}", s(x)),
                    Elbow(x) => format!("DEF-forearm.{}", s(x)),
                    Wrist(x) => format!("DEF-hand.{}", s(x)),
                    Hand(h) => {
                        let f = match h.finger {
                            Finger::Thumb => "thumb".to_owned(),
                            f => format!("f_{}", f.name()),
                        };
                        format!("DEF-{f}.0{}.{}", h.level, s(h.side))
                    }
                }
            }
        }
    }

    /// The preset's fingertip node name, `None` where the convention has no tip node.
    pub fn fingertip_name(self, side: Side, finger: Finger) -> Option<String> {
        match self {
            Self::MakeHuman => {
                Some(format!("{}_tip_{}", finger.name(), if side == Side::Left { "l" } else { "r" }))
            }
            Self::Mixamo => Some(format!(
                "{}Hand{}4",
                if side == Side::Left { "Left" } else { "Right" },
                mixamo_finger(finger)
            )),
            Self::Rigify | Self::Smplh => None,
        }
    }

    /// `name` with the preset's prefix removed and case folded, for matching.
    fn key(self, name: &str) -> String {
        let base = match self {
            // `mixamorig:`, `mixamorig1:`, `mixamorig_` (a renamed import), or no prefix.
            Self::Mixamo => {
                let lower = name.to_ascii_lowercase();
                if lower.starts_with("mixamorig") {
                    let rest = &name["mixamorig".len()..];
                    let rest = rest.trim_start_matches(|c: char| c.is_ascii_digit());
                    rest.strip_prefix(':').or_else(|| rest.strip_prefix('_')).unwrap_or(rest)
                } else {
                    name
                }
            }
            _ => name,
        };
        base.to_ascii_lowercase()
    }
}

fn mixamo_finger(finger: Finger) -> &'static str {
    match finger {
        Finger::Thumb => "Thumb",
        Finger::Index => "Index",
        Finger::Middle => "Middle",
        Finger::Ring => "Ring",
        Finger::Pinky => "Pinky",
    }
}

/// The largest user map read (a map of 62 names is a few kB).
pub const MAX_MAP_BYTES: u64 = 1 << 20;

/// A user's map: SMPL-H joint → rig joint name, and tips → rig node name (exact names).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UserMap {
    pub joints: BTreeMap<Joint, String>,
    pub fingertips: BTreeMap<(Side, Finger), String>,
}

/// Why a name map cannot be read or applied.
#[derive(Debug, thiserror::Error)]
pub enum NameMapError {
    #[error("cannot read name map {path}: {message}")]
    Read { path: PathBuf, message: String },
    #[error(
        "name map {path}: {key:?} is no SMPL-H joint name (e.g. \"left_wrist\", \"left_index1\", \"left_index_tip\")"
    )]
    UnknownKey { path: PathBuf, key: String },
    #[error("name map {path}: {key:?} maps to {value:?}, which is no joint of the rig's skin")]
    MissingRigJoint { path: PathBuf, key: String, value: String },
    #[error("name map {path}: {key:?} maps to {value:?}, which is no node of the file")]
    MissingRigNode { path: PathBuf, key: String, value: String },
    #[error("unknown name map {0:?}: give a preset (makehuman, ue4, mixamo, rigify, smplh) or a JSON file")]
    UnknownPreset(String),
    #[error(
        "the rig's skin joints match no name preset (makehuman, mixamo, rigify, smplh); give --map FILE.json"
    )]
    NoPresetMatches,
}

impl UserMap {
    /// Parses a user map from JSON text; `path` names it in messages.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, NameMapError> {
        let raw: BTreeMap<String, String> = serde_json::from_str(text).map_err(|e| NameMapError::Read {
            path: path.to_owned(),
            message: format!("{e} (expected an object of SMPL-H joint name → rig joint name)"),
        })?;
        let mut map = UserMap::default();
        for (key, value) in raw {
            if let Some(joint) = Joint::from_name(&key) {
                map.joints.insert(joint, value);
            } else if let Some(tip) = tip_from_name(&key) {
                map.fingertips.insert(tip, value);
            } else {
                return Err(NameMapError::UnknownKey { path: path.to_owned(), key });
            }
        }
        Ok(map)
    }

    /// Reads a user map file (bounded, as every JSON input).
    pub fn load(path: &Path) -> Result<Self, NameMapError> {
        let text = crate::input::read_json_text(path, MAX_MAP_BYTES)
            .map_err(|e| NameMapError::Read { path: path.to_owned(), message: e.to_string() })?;
        Self::from_json(&text, path)
    }
}

/// `left_index_tip` → (left, index).
fn tip_from_name(name: &str) -> Option<(Side, Finger)> {
    let rest = name.strip_suffix("_tip")?;
    let (side, finger) = rest.split_once('_')?;
    let side = match side {
        "left" => Side::Left,
        "right" => Side::Right,
        _ => return None,
    };
    let finger = Finger::MANO_ORDER.into_iter().find(|f| f.name() == finger)?;
    Some((side, finger))
}

/// The map a command was given.
#[derive(Clone, Debug, PartialEq)]
pub enum MapChoice {
    /// Detect the preset from the rig's names.
    Auto,
    Preset(NamePreset),
    /// A user map and the file it came from.
    User(UserMap, PathBuf),
}

impl MapChoice {
    /// `--map`'s value: a preset name, else a JSON file; `None` is auto-detection.
    pub fn from_arg(arg: Option<&str>) -> Result<Self, NameMapError> {
        let Some(arg) = arg else { return Ok(Self::Auto) };
        if let Some(p) = NamePreset::from_name(arg) {
            return Ok(Self::Preset(p));
        }
        let path = Path::new(arg);
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) || path.exists() {
            return Ok(Self::User(UserMap::load(path)?, path.to_owned()));
        }
        Err(NameMapError::UnknownPreset(arg.to_owned()))
    }
}

/// The names of a rig, as the check needs them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RigNames {
    /// The skin's joint node names, in skin order.
    pub skin_joints: Vec<String>,
    /// Every node name of the file (fingertips need not be skin joints).
    pub nodes: Vec<String>,
}

/// What a map finds in a rig.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RigCheck {
    /// `makehuman`, `mixamo`, `rigify`, `smplh` or the user map's path.
    pub map: String,
    /// True when the preset was detected rather than given.
    pub auto_detected: bool,
    /// SMPL-H joint → the rig joint it is, in SMPL-H order.
    pub found: Vec<(String, String)>,
    /// SMPL-H joints with no rig joint, in SMPL-H order.
    pub missing: Vec<String>,
    /// SMPL-H joints that more than one rig joint matches, with those joints.
    pub ambiguous: Vec<(String, Vec<String>)>,
    /// Fingertip nodes found (`left_index_tip` → node).
    pub fingertips: Vec<(String, String)>,
    /// Skin joints the map does not name.
    pub unmapped: Vec<String>,
    /// Each hand's joints are all found (wrist and 15 finger joints), left then right.
    pub hands_complete: [bool; 2],
}

impl RigCheck {
    /// All 52 SMPL-H joints found, none ambiguous: the rig loads as a body.
    pub fn complete(&self) -> bool {
        self.missing.is_empty() && self.ambiguous.is_empty()
    }

    /// The loader's map, when [`Self::complete`].
    pub fn skin_name_map(&self) -> Option<SkinNameMap> {
        if !self.complete() {
            return None;
        }
        let joints = self
            .found
            .iter()
            .filter_map(|(smplh, rig)| Some((rig.clone(), Joint::from_name(smplh)?)))
            .collect::<HashMap<_, _>>();
        let fingertips = self
            .fingertips
            .iter()
            .filter_map(|(tip, node)| Some((node.clone(), tip_from_name(tip)?)))
            .collect::<HashMap<_, _>>();
        Some(SkinNameMap { joints, fingertips })
    }
}

fn tip_key(side: Side, finger: Finger) -> String {
    format!("{}_{}_tip", side.name(), finger.name())
}

/// Matches one preset against a rig (no detection).
pub fn check_preset(rig: &RigNames, preset: NamePreset) -> RigCheck {
    let mut by_key: HashMap<String, Vec<&str>> = HashMap::new();
    for name in &rig.skin_joints {
        by_key.entry(preset.key(name)).or_default().push(name);
    }
    let mut check = RigCheck { map: preset.name().to_owned(), ..Default::default() };
    let mut named = vec![false; rig.skin_joints.len()];
    for joint in Joint::all() {
        let key = preset.key(&preset.joint_name(joint));
        match by_key.get(&key).map(Vec::as_slice) {
            None | Some([]) => check.missing.push(joint.name().to_owned()),
            Some([one]) => check.found.push((joint.name().to_owned(), (*one).to_owned())),
            Some(many) => check
                .ambiguous
                .push((joint.name().to_owned(), many.iter().map(|s| (*s).to_owned()).collect())),
        }
    }
    for (i, name) in rig.skin_joints.iter().enumerate() {
        let key = preset.key(name);
        named[i] = Joint::all().any(|j| preset.key(&preset.joint_name(j)) == key);
    }
    check.unmapped =
        rig.skin_joints.iter().zip(&named).filter(|(_, n)| !**n).map(|(s, _)| s.clone()).collect();
    for side in Side::BOTH {
        for finger in Finger::MANO_ORDER {
            let Some(tip) = preset.fingertip_name(side, finger) else { continue };
            let key = preset.key(&tip);
            let hits: Vec<&String> = rig.nodes.iter().filter(|n| preset.key(n) == key).collect();
            if let [one] = hits.as_slice() {
                check.fingertips.push((tip_key(side, finger), (*one).clone()));
            }
        }
    }
    check.hands_complete = hands_complete(&check);
    check
}

fn hands_complete(check: &RigCheck) -> [bool; 2] {
    Side::BOTH.map(|side| {
        std::iter::once(Joint::Wrist(side))
            .chain(Joint::hand(side))
            .all(|j| check.found.iter().any(|(s, _)| s == j.name()))
    })
}

/// Applies a user map to a rig: every name it gives must be in the file.
pub fn check_user_map(rig: &RigNames, map: &UserMap, path: &Path) -> Result<RigCheck, NameMapError> {
    let mut check = RigCheck { map: path.display().to_string(), ..Default::default() };
    for (joint, rig_name) in &map.joints {
        if !rig.skin_joints.iter().any(|n| n == rig_name) {
            return Err(NameMapError::MissingRigJoint {
                path: path.to_owned(),
                key: joint.name().to_owned(),
                value: rig_name.clone(),
            });
        }
    }
    for ((side, finger), node) in &map.fingertips {
        if !rig.nodes.iter().any(|n| n == node) {
            return Err(NameMapError::MissingRigNode {
                path: path.to_owned(),
                key: tip_key(*side, *finger),
                value: node.clone(),
            });
        }
        check.fingertips.push((tip_key(*side, *finger), node.clone()));
    }
    // Two SMPL-H joints on one rig joint is as ambiguous as one joint on two.
    let mut users: HashMap<&str, Vec<Joint>> = HashMap::new();
    for (joint, rig_name) in &map.joints {
        users.entry(rig_name.as_str()).or_default().push(*joint);
    }
    for joint in Joint::all() {
        match map.joints.get(&joint) {
            None => check.missing.push(joint.name().to_owned()),
            Some(rig_name) if users[rig_name.as_str()].len() > 1 => {
                check.ambiguous.push((joint.name().to_owned(), vec![rig_name.clone()]))
            }
            Some(rig_name) => check.found.push((joint.name().to_owned(), rig_name.clone())),
        }
    }
    check.unmapped = rig.skin_joints.iter().filter(|n| !users.contains_key(n.as_str())).cloned().collect();
    check.hands_complete = hands_complete(&check);
    Ok(check)
}

/// The check under a choice: a given preset, a user map, or the preset matching most joints.
pub fn check_rig(rig: &RigNames, choice: &MapChoice) -> Result<RigCheck, NameMapError> {
    match choice {
        MapChoice::Preset(p) => Ok(check_preset(rig, *p)),
        MapChoice::User(map, path) => check_user_map(rig, map, path),
        MapChoice::Auto => {
            let best = NamePreset::ALL
                .into_iter()
                .map(|p| check_preset(rig, p))
                .enumerate()
                .max_by_key(|(i, c)| (c.found.len() + c.ambiguous.len(), std::cmp::Reverse(*i)))
                .map(|(_, c)| c)
                .filter(|c| !c.found.is_empty() || !c.ambiguous.is_empty())
                .ok_or(NameMapError::NoPresetMatches)?;
            Ok(RigCheck { auto_detected: true, ..best })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::gltf_skin::{gltf_skin_from_slice_mapped, rig_names_from_slice};
    use crate::body::test_rig::{RigSpec, rig_glb};

    fn path() -> PathBuf {
        PathBuf::from("test_rig.glb")
    }

    /// Builds a rig named by `preset` (with `prefix` before each name), checks it with the preset
    /// given and detected, and loads it as a body: each SMPL-H joint is the rig's joint of that name.
    fn preset_round(preset: NamePreset, prefix: &str, spec: &RigSpec) {
        let name = |j: Joint| format!("{prefix}{}", preset.joint_name(j));
        let glb = rig_glb(&name, spec);
        let rig = rig_names_from_slice(&glb, &path()).unwrap();
        for choice in [MapChoice::Preset(preset), MapChoice::Auto] {
            let check = check_rig(&rig, &choice).unwrap();
            assert_eq!(check.map, preset.name(), "{choice:?}");
            assert!(
                check.complete(),
                "{preset:?}: missing {:?} ambiguous {:?}",
                check.missing,
                check.ambiguous
            );
            assert_eq!(check.found.len(), 52);
            assert_eq!(check.hands_complete, [true, true]);
            let extra: Vec<&String> = spec.extra.iter().map(|(n, _, _)| n).collect();
            assert_eq!(check.unmapped.iter().collect::<Vec<_>>(), extra);
        }
        let (model, _, check) = gltf_skin_from_slice_mapped(&glb, &path(), None, &MapChoice::Auto).unwrap();
        for joint in Joint::all() {
            assert_eq!(model.joint_names[model.joint(joint)], name(joint), "{preset:?} {joint}");
        }
        assert_eq!(check.fingertips.len(), spec.tips.len());
        // The tips are the named nodes, carried rigidly by the finger's third joint.
        for (_, side, finger) in &spec.tips {
            let tip = model.fingertips[side.index()][finger.mano_index()];
            let third = model.hand_joint(*side, *finger, 3);
            assert!(matches!(tip, crate::body::SkinnedPoint::Rigid { joint, .. } if joint == third));
        }
    }

    fn tips(preset: NamePreset, prefix: &str) -> Vec<(String, Side, Finger)> {
        let mut v = Vec::new();
        for side in Side::BOTH {
            for finger in Finger::MANO_ORDER {
                if let Some(n) = preset.fingertip_name(side, finger) {
                    v.push((format!("{prefix}{n}"), side, finger));
                }
            }
        }
        v
    }

    #[test]
    fn makehuman_rig_maps_and_loads() {
        let spec = RigSpec { tips: tips(NamePreset::MakeHuman, ""), ..Default::default() };
        preset_round(NamePreset::MakeHuman, "", &spec);
        assert_eq!(NamePreset::from_name("UE4"), Some(NamePreset::MakeHuman));
    }

    #[test]
    fn mixamo_rig_maps_with_its_prefix_and_oriented_joints() {
        let spec = RigSpec {
            tips: tips(NamePreset::Mixamo, "mixamorig:"),
            extra: vec![("mixamorig:HeadTop_End".into(), Joint::Head, None)],
            oriented: true,
        };
        preset_round(NamePreset::Mixamo, "mixamorig:", &spec);
        assert_eq!(NamePreset::Mixamo.joint_name(hand(Side::Left, Finger::Index, 1)), "LeftHandIndex1");
        let spec = RigSpec { tips: tips(NamePreset::Mixamo, "mixamorig1:"), ..Default::default() };
        preset_round(NamePreset::Mixamo, "mixamorig1:", &spec);
    }

    fn hand(side: Side, finger: Finger, level: u8) -> Joint {
        Joint::Hand(crate::body::HandJoint { side, finger, level })
    }

    #[test]
    fn rigify_deform_bones_map_with_twist_and_palm_bones_unmapped() {
        let spec = RigSpec {
            extra: vec![
                ("DEF-upper_arm.L.001".into(), Joint::Shoulder(Side::Left), Some(Joint::Elbow(Side::Left))),
                ("DEF-forearm.R.001".into(), Joint::Elbow(Side::Right), Some(Joint::Wrist(Side::Right))),
                ("DEF-palm.01.L".into(), Joint::Wrist(Side::Left), None),
            ],
            oriented: true,
            ..Default::default()
        };
        preset_round(NamePreset::Rigify, "", &spec);
        assert_eq!(NamePreset::Rigify.joint_name(hand(Side::Left, Finger::Index, 1)), "DEF-f_index.01.L");
        assert_eq!(NamePreset::Rigify.joint_name(hand(Side::Right, Finger::Thumb, 3)), "DEF-thumb.03.R");
    }

    #[test]
    fn smplh_names_map() {
        preset_round(NamePreset::Smplh, "", &RigSpec::default());
    }

    #[test]
    fn a_name_twice_up_to_case_or_prefix_is_ambiguous_and_refused() {
        let spec = RigSpec {
            extra: vec![("mixamorig1:LeftHand".into(), Joint::Elbow(Side::Left), None)],
            ..Default::default()
        };
        let glb = rig_glb(&|j| format!("mixamorig:{}", NamePreset::Mixamo.joint_name(j)), &spec);
        let rig = rig_names_from_slice(&glb, &path()).unwrap();
        let check = check_rig(&rig, &MapChoice::Auto).unwrap();
        assert_eq!(check.map, "mixamo");
        assert_eq!(
            check.ambiguous,
            vec![(
                "left_wrist".to_owned(),
                vec!["mixamorig1:LeftHand".to_owned(), "mixamorig:LeftHand".to_owned()]
            )]
        );
        assert!(!check.complete());
        assert_eq!(check.hands_complete, [false, true]);
        let e = gltf_skin_from_slice_mapped(&glb, &path(), None, &MapChoice::Auto).unwrap_err().to_string();
        assert!(e.contains("ambiguous left_wrist (mixamorig1:LeftHand / mixamorig:LeftHand)"), "{e}");
    }

    #[test]
    fn a_rig_without_hands_reports_them_missing() {
        // Finger joints renamed to something no preset knows.
        let name = |j: Joint| match j {
            Joint::Hand(h) => format!("digit_{}_{}_{}", h.side.name(), h.finger.name(), h.level),
            j => NamePreset::Mixamo.joint_name(j),
        };
        let glb = rig_glb(&name, &RigSpec::default());
        let rig = rig_names_from_slice(&glb, &path()).unwrap();
        let check = check_rig(&rig, &MapChoice::Auto).unwrap();
        assert_eq!(check.map, "mixamo");
        assert_eq!(check.found.len(), 22);
        assert_eq!(check.missing.len(), 30);
        assert_eq!(check.hands_complete, [false, false]);
        assert!(check.missing.contains(&"right_thumb3".to_owned()));
        let e = gltf_skin_from_slice_mapped(&glb, &path(), None, &MapChoice::Auto).unwrap_err().to_string();
        assert!(e.contains("missing left_index1, left_index2"), "{e}");
    }

    #[test]
    fn user_map_names_rig_joints_exactly_and_a_missing_one_is_an_error() {
        let name = |j: Joint| format!("J_{}", j.smplh_index());
        let glb = rig_glb(&name, &RigSpec::default());
        let rig = rig_names_from_slice(&glb, &path()).unwrap();
        let map_path = PathBuf::from("my_map.json");
        let full: BTreeMap<String, String> = Joint::all().map(|j| (j.name().to_owned(), name(j))).collect();
        let text = serde_json::to_string(&full).unwrap();
        let map = UserMap::from_json(&text, &map_path).unwrap();
        let choice = MapChoice::User(map, map_path.clone());
        let check = check_rig(&rig, &choice).unwrap();
        assert!(check.complete());
        assert_eq!(check.map, "my_map.json");
        let (model, _, _) = gltf_skin_from_slice_mapped(&glb, &path(), None, &choice).unwrap();
        assert_eq!(model.joint_names[model.joint(Joint::Wrist(Side::Right))], "J_21");
        // No preset knows these names.
        assert!(matches!(check_rig(&rig, &MapChoice::Auto), Err(NameMapError::NoPresetMatches)));

        let mut bad = full.clone();
        bad.insert("left_wrist".into(), "Hand_L".into());
        let map = UserMap::from_json(&serde_json::to_string(&bad).unwrap(), &map_path).unwrap();
        let e = check_rig(&rig, &MapChoice::User(map, map_path.clone())).unwrap_err().to_string();
        assert_eq!(
            e,
            "name map my_map.json: \"left_wrist\" maps to \"Hand_L\", which is no joint of the rig's skin"
        );
        let e = UserMap::from_json(r#"{"left_wirst": "J_20"}"#, &map_path).unwrap_err().to_string();
        assert!(e.contains("\"left_wirst\" is no SMPL-H joint name"), "{e}");
        let mut partial = full;
        partial.remove("right_pinky2");
        let map = UserMap::from_json(&serde_json::to_string(&partial).unwrap(), &map_path).unwrap();
        let check = check_rig(&rig, &MapChoice::User(map, map_path)).unwrap();
        assert_eq!(check.missing, vec!["right_pinky2".to_owned()]);
        assert_eq!(check.unmapped, vec![name(hand(Side::Right, Finger::Pinky, 2))]);
    }
}
