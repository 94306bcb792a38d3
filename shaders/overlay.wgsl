// Lines and points over the scene, sized in pixels: every segment and every point is one
// instance, expanded here into a screen-aligned quad (two triangles, six vertices) using the
// camera's image size. Rust side: src/render/overlay.rs.
//
// Spaces: `world`, `camera` (OpenCV: +x right, +y down, +z forward), `clip`, and pixels of the
// camera's image (origin top-left, +y down, pixel centres at half-integers).

struct View {
    clip_from_camera: mat4x4<f32>,
    camera_from_world: mat4x4<f32>,
    // x, y: the camera's image size, pixels; z: the near plane's depth, metres; w: metres per
    // pixel at depth 1 (one over the mean focal length).
    image: vec4<f32>,
};

@group(0) @binding(0) var<uniform> view: View;

// Outside the clip volume (z < 0): a primitive made of it is dropped.
const NOWHERE: vec4<f32> = vec4<f32>(0.0, 0.0, -2.0, 1.0);

// Quad corners, two triangles: x is 0 at the start (points: left) and 1 at the end (right),
// y the side, −1 or +1.
const CORNERS: array<vec2<f32>, 6> = array<vec2<f32>, 6>(
    vec2<f32>(0.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(0.0, 1.0),
    vec2<f32>(0.0, 1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
);

fn corner(index: u32) -> vec2<f32> {
    var corners = CORNERS;
    return corners[index % 6u];
}

// Depth tests see a line as a tube and a point as a ball of its on-screen radius: scaling about
// the camera centre keeps the pixel and brings the position nearer by `radius_px` pixels' worth
// of metres at its depth, the front of that tube or ball. So a marker on a surface is not cut by
// the surface it sits on.
fn towards_eye(p_in_camera: vec3<f32>, radius_px: f32) -> vec3<f32> {
    return p_in_camera * (1.0 - min(radius_px * view.image.w, 0.5));
}

// Slightly in front of the near plane, so that clipped ends are not lost to rounding.
fn near_depth() -> f32 {
    return view.image.z * 1.001;
}

fn pixel_from_clip(p_in_clip: vec4<f32>) -> vec2<f32> {
    let ndc = p_in_clip.xy / p_in_clip.w;
    return vec2<f32>(0.5 * (ndc.x + 1.0) * view.image.x, 0.5 * (1.0 - ndc.y) * view.image.y);
}

// `p_in_clip` moved by `offset_px` pixels in the image (+y down, NDC y up).
fn offset_in_clip(p_in_clip: vec4<f32>, offset_px: vec2<f32>) -> vec4<f32> {
    let offset_ndc = vec2<f32>(2.0 * offset_px.x / view.image.x, -2.0 * offset_px.y / view.image.y);
    return p_in_clip + vec4<f32>(offset_ndc * p_in_clip.w, 0.0, 0.0);
}

struct LineIn {
    @location(0) start_in_world: vec3<f32>,
    @location(1) width_px: f32,
    @location(2) end_in_world: vec3<f32>,
    @location(3) colour: vec4<f32>,
};

struct LineOut {
    @builtin(position) position_in_clip: vec4<f32>,
    @location(0) colour: vec4<f32>,
};

// A segment is the rectangle of its projected endpoints widened by `width_px` across the
// segment, ends cut square at the endpoints. The part in front of the near plane is drawn.
@vertex
fn vs_line(@builtin(vertex_index) index: u32, line: LineIn) -> LineOut {
    var out: LineOut;
    out.colour = line.colour;
    let half_width = 0.5 * line.width_px;
    var a = towards_eye((view.camera_from_world * vec4<f32>(line.start_in_world, 1.0)).xyz, half_width);
    var b = towards_eye((view.camera_from_world * vec4<f32>(line.end_in_world, 1.0)).xyz, half_width);
    let near = near_depth();
    if a.z < near && b.z < near {
        out.position_in_clip = NOWHERE;
        return out;
    }
    if a.z < near {
        a = mix(a, b, (near - a.z) / (b.z - a.z));
    } else if b.z < near {
        b = mix(b, a, (near - b.z) / (a.z - b.z));
    }
    let a_in_clip = view.clip_from_camera * vec4<f32>(a, 1.0);
    let b_in_clip = view.clip_from_camera * vec4<f32>(b, 1.0);
    let along_px = pixel_from_clip(b_in_clip) - pixel_from_clip(a_in_clip);
    let length_px = length(along_px);
    var direction = vec2<f32>(1.0, 0.0);
    if length_px > 1e-6 {
        direction = along_px / length_px;
    }
    let across = vec2<f32>(-direction.y, direction.x);
    let c = corner(index);
    let end_in_clip = select(a_in_clip, b_in_clip, c.x > 0.5);
    out.position_in_clip = offset_in_clip(end_in_clip, c.y * half_width * across);
    return out;
}

@fragment
fn fs_line(in: LineOut) -> @location(0) vec4<f32> {
    return in.colour;
}

struct PointIn {
    @location(0) position_in_world: vec3<f32>,
    @location(1) radius_px: f32,
    @location(2) colour: vec4<f32>,
};

struct PointOut {
    @builtin(position) position_in_clip: vec4<f32>,
    @location(0) colour: vec4<f32>,
    // From the point's projection to this fragment, pixels.
    @location(1) @interpolate(linear) offset_px: vec2<f32>,
    @location(2) @interpolate(flat) radius_px: f32,
};

// A point is a disc of `radius_px` centred on its projection; a square one pixel larger than
// the disc is rasterised and the fragment shader cuts the disc out.
@vertex
fn vs_point(@builtin(vertex_index) index: u32, point: PointIn) -> PointOut {
    var out: PointOut;
    out.colour = point.colour;
    out.radius_px = point.radius_px;
    let p_in_camera = (view.camera_from_world * vec4<f32>(point.position_in_world, 1.0)).xyz;
    let p = towards_eye(p_in_camera, point.radius_px);
    if p.z < near_depth() {
        out.position_in_clip = NOWHERE;
        out.offset_px = vec2<f32>(0.0);
        return out;
    }
    let c = corner(index);
    let offset_px = vec2<f32>(2.0 * c.x - 1.0, c.y) * (point.radius_px + 1.0);
    out.position_in_clip = offset_in_clip(view.clip_from_camera * vec4<f32>(p, 1.0), offset_px);
    out.offset_px = offset_px;
    return out;
}

@fragment
fn fs_point(in: PointOut) -> @location(0) vec4<f32> {
    if dot(in.offset_px, in.offset_px) > in.radius_px * in.radius_px {
        discard;
    }
    return in.colour;
}
