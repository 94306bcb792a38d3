// Opaque triangle meshes: per-vertex colour, Lambert shading from lights fixed to the camera,
// both sides of every surface lit. Rust side: src/render/mesh_renderer.rs.
//
// Spaces: `object` (the mesh's own), `camera` (OpenCV: +x right, +y down, +z forward), `clip`.

struct Frame {
    clip_from_camera: mat4x4<f32>,
    // Unit direction from a surface towards the key light, camera space; w unused.
    to_key_light_in_camera: vec4<f32>,
    // x: ambient, y: key light, z: headlight strength; w unused.
    light_strengths: vec4<f32>,
};

struct Draw {
    camera_from_object: mat4x4<f32>,
    // Inverse transpose of the linear part of camera_from_object (for normals); w row/col unused.
    normal_camera_from_object: mat4x4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(1) @binding(0) var<uniform> draw: Draw;

struct VertexIn {
    @location(0) position_in_object: vec3<f32>,
    @location(1) normal_in_object: vec3<f32>,
    @location(2) colour: vec4<f32>,
};

struct VertexOut {
    @builtin(position) position_in_clip: vec4<f32>,
    @location(0) position_in_camera: vec3<f32>,
    @location(1) normal_in_camera: vec3<f32>,
    @location(2) colour: vec4<f32>,
};

@vertex
fn vs_main(in: VertexIn) -> VertexOut {
    let position_in_camera = draw.camera_from_object * vec4<f32>(in.position_in_object, 1.0);
    var out: VertexOut;
    out.position_in_clip = frame.clip_from_camera * position_in_camera;
    out.position_in_camera = position_in_camera.xyz;
    out.normal_in_camera = (draw.normal_camera_from_object * vec4<f32>(in.normal_in_object, 0.0)).xyz;
    out.colour = in.colour;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    // The camera sits at the origin of camera space.
    let to_eye = normalize(-in.position_in_camera);
    var normal = to_eye;
    let normal_length = length(in.normal_in_camera);
    if normal_length > 1e-8 {
        normal = in.normal_in_camera / normal_length;
    }
    // Meshes may be open: light the back side as if it faced the camera.
    if dot(normal, to_eye) < 0.0 {
        normal = -normal;
    }
    let key = max(dot(normal, frame.to_key_light_in_camera.xyz), 0.0);
    let head = max(dot(normal, to_eye), 0.0);
    let s = frame.light_strengths;
    let shade = s.x + s.y * key + s.z * head;
    return vec4<f32>(in.colour.rgb * shade, in.colour.a);
}
