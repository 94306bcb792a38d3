"""Imports a grasphoi result.glb with Blender's own glTF importer and checks it is a rig.

By hand, not in CI (Blender as a Python module, `bpy` on PyPI, needs the Python its wheel was
built for: bpy 4.2 wants 3.11):

    python3.11 -m venv /tmp/bpyenv && /tmp/bpyenv/bin/pip install bpy==4.2.0
    /tmp/bpyenv/bin/python scripts/blender_check.py results/result.glb [JOINTS]

Checks: one armature with every joint of the skin (JOINTS, default 53 for the built-in body);
the body mesh skinned to it (an Armature modifier, one vertex group per joint); a camera; an
action with keys at frames 0, 1 and 2 (grasphoi writes keyframe k at k/24 s); and the body
upright in Blender's Z-up world at every frame (head above both feet). Prints what it found and
exits 1 when a check fails.
"""

import sys

import bpy
import mathutils

args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
path = args[0]
want_joints = int(args[1]) if len(args) > 1 else 53

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)

failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


objects = list(bpy.data.objects)
armatures = [o for o in objects if o.type == "ARMATURE"]
cameras = [o for o in objects if o.type == "CAMERA"]
meshes = [o for o in objects if o.type == "MESH"]
print(f"objects: {sorted((o.type, o.name) for o in objects)}")
check(len(armatures) == 1, f"one armature ({len(armatures)})")
arm = armatures[0]
bones = [b.name for b in arm.data.bones]
check(len(bones) == want_joints, f"armature has all {want_joints} joints ({len(bones)}: {bones[:4]} …)")

body = next((m for m in meshes if m.name.startswith("body")), None)
check(body is not None, "a body mesh")
mods = [m for m in body.modifiers if m.type == "ARMATURE"]
check(len(mods) == 1 and mods[0].object == arm, "the body is skinned to the armature (Armature modifier)")
groups = {g.name for g in body.vertex_groups}
check(set(bones) <= groups, f"a vertex group per joint ({len(groups)} groups)")

check(len(cameras) == 1, f"a camera ({[c.name for c in cameras]})")
cam = cameras[0].data
print(f"camera: sensor fit {cam.sensor_fit}, angle_y {cam.angle_y:.6f} rad, lens {cam.lens:.3f} mm")

# glTF's camera looks down its −Z; grasphoi's optical axis (+z of the camera frame) is glTF's −Z
# and Blender's +Y, and the body stands in front of the camera.
view = (cameras[0].matrix_world.to_3x3() @ mathutils.Vector((0.0, 0.0, -1.0))).normalized()
print(f"camera at {tuple(round(x, 4) for x in cameras[0].matrix_world.translation)}, looking along {tuple(round(x, 4) for x in view)}")
check(view.y > 0.999, "the camera looks along Blender's +Y (the photo's optical axis)")
check(cameras[0].matrix_world.translation.length < 1e-4, "the camera sits at the origin")

frames = set()
for action in bpy.data.actions:
    for fc in action.fcurves:
        frames.update(round(k.co.x, 3) for k in fc.keyframe_points)
print(f"actions: {[a.name for a in bpy.data.actions]}; key frames {sorted(frames)}")
check({0.0, 1.0, 2.0} <= frames, "keys at frames 0, 1, 2")

scene = bpy.context.scene
poses = {}
for frame in (0, 1, 2):
    scene.frame_set(frame)
    bpy.context.view_layer.update()

    def z(name):
        return (arm.matrix_world @ arm.pose.bones[name].head).z

    head, left, right = z("head"), z("foot_l"), z("foot_r")
    check(head > left + 0.8 and head > right + 0.8, f"frame {frame}: head z {head:.3f} above feet {left:.3f}, {right:.3f}")
    # The skinned mesh itself (the modifier evaluated): its highest point is above its lowest by
    # a body's height.
    evaluated = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    zs = [(evaluated.matrix_world @ v.co).z for v in evaluated.data.vertices]
    print(f"frame {frame}: skinned body z from {min(zs):.3f} to {max(zs):.3f} m")
    ys = [(evaluated.matrix_world @ v.co).y for v in evaluated.data.vertices]
    check(sum(ys) / len(ys) > 0.1, f"frame {frame}: the body is in front of the camera (mean y {sum(ys) / len(ys):.3f} m)")
    poses[frame] = {b.name: (arm.matrix_world @ b.matrix).copy() for b in arm.pose.bones}

moved = [n for n in poses[0] if (poses[0][n].translation - poses[2][n].translation).length > 1e-4]
check(len(moved) > 0, f"joints move between frames 0 and 2 ({len(moved)}: {moved[:5]} …)")

print("blender check: " + ("passed" if not failures else f"{len(failures)} failed"))
sys.exit(1 if failures else 0)
