// Meshes in egui's conventions drawn into a window pass someone else owns (the editor's egui
// pass), with a fragment shader that does little per pixel. Rust side: src/render/composite.rs.
//
// The vertex stage is egui-wgpu's, term for term (positions in points over the screen size in
// points; colours premultiplied sRGBA bytes packed in a u32), and the fragment stage is its
// "predictable" nearest filtering (the texel `floor(uv · size)`, clamped) times the colour, with
// egui's blending set on the pipeline: for the same mesh the pixels are egui's. What it leaves
// out is the rest of egui's fragment shader (every filtering and wrap mode, dithering), which a
// CPU rasterizer runs for every pixel whether used or not.

struct Screen {
    // x, y: the screen size in points (pixels over pixels per point); z, w unused.
    size: vec4<f32>,
};

@group(0) @binding(0) var<uniform> screen: Screen;
@group(1) @binding(0) var mesh_texture: texture_2d<f32>;

struct VertexOut {
    @location(0) tex_coord: vec2<f32>,
    @location(1) colour: vec4<f32>,
    @builtin(position) position: vec4<f32>,
};

// [u8; 4] sRGBA as u32 -> [r, g, b, a] in 0..1 (egui-wgpu's `unpack_color`).
fn unpack_colour(colour: u32) -> vec4<f32> {
    return vec4<f32>(
        f32(colour & 255u),
        f32((colour >> 8u) & 255u),
        f32((colour >> 16u) & 255u),
        f32((colour >> 24u) & 255u),
    ) / 255.0;
}

@vertex
fn vs_main(
    @location(0) a_pos: vec2<f32>,
    @location(1) a_tex_coord: vec2<f32>,
    @location(2) a_colour: u32,
) -> VertexOut {
    var out: VertexOut;
    out.tex_coord = a_tex_coord;
    out.colour = unpack_colour(a_colour);
    out.position = vec4<f32>(
        2.0 * a_pos.x / screen.size.x - 1.0,
        1.0 - 2.0 * a_pos.y / screen.size.y,
        0.0,
        1.0,
    );
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let texture_size = vec2<i32>(textureDimensions(mesh_texture, 0));
    let texture_size_f = vec2<f32>(texture_size);
    let texel = clamp(
        vec2<i32>(floor(in.tex_coord * texture_size_f)),
        vec2<i32>(0, 0),
        texture_size - vec2<i32>(1, 1),
    );
    return in.colour * textureLoad(mesh_texture, texel, 0);
}
