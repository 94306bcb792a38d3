"""Checks a `grasphoi fix` output with Blender's own glTF importer, and makes the issue's
acceptance input with Blender's own exporter.

By hand, not in CI (bpy 4.2 on Python 3.11, as for scripts/blender_check.py):

    /tmp/bpyenv/bin/python scripts/blender_fix_check.py compare INPUT.glb FIXED.glb FRAME
    /tmp/bpyenv/bin/python scripts/blender_fix_check.py reexport INPUT.glb BLENDER.glb \
        [PROP FRAME BONE MM [parent]]

`compare` imports both files and checks that the fixed one has the same skeleton (bone names,
parents and rest matrices), the same objects and the same action frame range, that every posed
bone matches at every keyed frame but FRAME, and that some bone differs at FRAME. Exits 1 when a
check fails.

`reexport` imports INPUT with Blender's importer and writes it back with Blender's exporter
(`bpy.ops.export_scene.gltf`, GLB, animations on), the file an artist would hand to `grasphoi
fix`; with PROP FRAME BONE MM, the prop object is first moved MM millimetres toward BONE's
head at FRAME and keyed there (a keyframe where the fingers penetrate); with `parent`, it is then
parented to BONE (its own keys dropped), a prop carried by the hand.
"""

import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
mode = args[0]


def load(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    arm = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    return arm


if mode == "reexport":
    arms = load(args[1])
    if len(args) > 3:
        # Push the prop toward a bone at one frame, so the fingers penetrate there.
        import mathutils

        prop, frame, bone, mm = bpy.data.objects[args[3]], int(args[4]), args[5], float(args[6])
        bpy.context.scene.frame_set(frame)
        target = arms[0].matrix_world @ arms[0].pose.bones[bone].head
        here = prop.matrix_world.translation
        delta = (target - here).normalized() * (mm / 1000.0)
        prop.matrix_world = mathutils.Matrix.Translation(delta) @ prop.matrix_world
        prop.keyframe_insert("location", frame=frame)
        print(f"moved {prop.name} by {mm} mm toward {bone} at frame {frame}")
        if len(args) > 7 and args[7] == "parent":
            # Carried by the bone from here on: its own keys dropped, parented keeping the pose.
            world = prop.matrix_world.copy()
            prop.animation_data_clear()
            prop.parent = arms[0]
            prop.parent_type = "BONE"
            prop.parent_bone = bone
            bpy.context.view_layer.update()
            prop.matrix_world = world
            print(f"parented {prop.name} to bone {bone}")
    bpy.ops.export_scene.gltf(filepath=args[2], export_format="GLB", export_animations=True)
    print("wrote", args[2])
    sys.exit(0)


def snapshot(path):
    arms = load(path)
    scene = bpy.context.scene
    out = {"objects": sorted(o.name for o in bpy.data.objects), "bones": {}, "poses": {}}
    if not arms:
        return out
    arm = arms[0]
    for b in arm.data.bones:
        out["bones"][b.name] = (b.parent.name if b.parent else None, [list(r) for r in b.matrix_local])
    action = arm.animation_data.action if arm.animation_data else None
    frames = set()
    if action:
        for fc in action.fcurves:
            frames.update(int(round(k.co[0])) for k in fc.keyframe_points)
        out["range"] = tuple(action.frame_range)
    out["frames"] = sorted(frames)
    for f in out["frames"]:
        scene.frame_set(f)
        out["poses"][f] = {p.name: [list(r) for r in p.matrix] for p in arm.pose.bones}
    return out


a = snapshot(args[1])
b = snapshot(args[2])
frame = int(args[3])
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def close(m, n, eps=1e-5):
    return all(abs(x - y) <= eps for r, s in zip(m, n) for x, y in zip(r, s))


check(len(a["bones"]) > 0, f"an armature with {len(a['bones'])} bones")
check(a["objects"] == b["objects"], "the same objects")
check(a["bones"].keys() == b["bones"].keys(), "the same bone names")
check(
    all(a["bones"][n][0] == b["bones"][n][0] and close(a["bones"][n][1], b["bones"][n][1]) for n in a["bones"]),
    "the same parents and rest matrices",
)
check(a.get("range") == b.get("range"), f"the same action frame range {a.get('range')}")
check(frame in b["frames"], f"frame {frame} keyed in the fixed file")
same_elsewhere = all(
    close(a["poses"][f][n], b["poses"][f][n]) for f in a["frames"] if f != frame for n in a["poses"][f]
)
check(same_elsewhere, f"every bone posed the same at frames {[f for f in a['frames'] if f != frame]}")
moved = [n for n in a["poses"].get(frame, {}) if not close(a["poses"][frame][n], b["poses"][frame][n])]
check(len(moved) > 0, f"{len(moved)} bones changed at frame {frame}: {', '.join(moved[:8])}")
sys.exit(1 if failures else 0)
