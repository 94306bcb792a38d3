// The input photo behind everything: one triangle that covers the viewport, the photo stretched
// over it so that its corners are the viewport's. Rust side: src/render/background.rs.
//
// With the camera's image size equal to the photo's (the camera's intrinsics are the photo's),
// target pixel (u, v) samples the photo at its pixel centre (u + ½, v + ½), so it reads photo
// pixel (u, v) exactly. The photo's bytes are written unchanged, like every colour here.
//
// `window` is the part of the photo stretched over the viewport (a zoomed view): texture
// coordinates (u_min, v_min, u_max, v_max); (0, 0, 1, 1) is the whole photo, and the maths then
// gives the same coordinates as without it. Off the photo nothing is written (the clear colour
// stays).

@group(0) @binding(0) var photo: texture_2d<f32>;
@group(0) @binding(1) var photo_sampler: sampler;
@group(0) @binding(2) var<uniform> window: vec4<f32>;

struct VertexOut {
    @builtin(position) position_in_clip: vec4<f32>,
    // Photo coordinates: (0, 0) top-left corner, (1, 1) bottom-right corner.
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> VertexOut {
    // Vertices 0, 1, 2 at uv (0, 0), (2, 0), (0, 2): the triangle holds the unit square.
    let uv = vec2<f32>(f32((index << 1u) & 2u), f32(index & 2u));
    var out: VertexOut;
    // uv (0, 0) is NDC (−1, +1), the top-left corner; uv (1, 1) is NDC (+1, −1). The depth is
    // irrelevant (no depth test or write) but must lie inside wgpu's [0, 1].
    out.position_in_clip = vec4<f32>(2.0 * uv.x - 1.0, 1.0 - 2.0 * uv.y, 0.5, 1.0);
    out.uv = mix(window.xy, window.zw, uv);
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    // Sampled before the test: sampling needs uniform control flow.
    let colour = textureSample(photo, photo_sampler, in.uv);
    if any(in.uv < vec2<f32>(0.0)) || any(in.uv > vec2<f32>(1.0)) {
        discard;
    }
    return colour;
}
