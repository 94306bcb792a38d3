//! The one error type of the renderer.

/// Why something in [`crate::render`] failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No graphics adapter at all: on a machine without a GPU, Mesa's CPU Vulkan driver is needed.
    #[error(
        "no wgpu adapter found (backends searched: {backends}); install Mesa's lavapipe CPU Vulkan \
         driver: `apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1` \
         (WGPU_BACKEND restricts the search)"
    )]
    NoAdapter { backends: String },
    #[error("the adapter {adapter:?} refused to create a device: {source}")]
    RequestDevice { adapter: String, source: wgpu::RequestDeviceError },
    #[error("the camera is not usable: {reason}")]
    InvalidCamera { reason: String },
    #[error(
        "the camera is {camera_width}x{camera_height} px but the target is {target_width}x{target_height} px"
    )]
    CameraTargetMismatch { camera_width: u32, camera_height: u32, target_width: u32, target_height: u32 },
    #[error("the pipeline draws {pipeline:?} but the target is {target:?}")]
    FormatMismatch { pipeline: wgpu::TextureFormat, target: wgpu::TextureFormat },
    #[error("a {width}x{height} px target is not allowed (each side must be 1..={max_side} px)")]
    InvalidTargetSize { width: u32, height: u32, max_side: u32 },
    #[error("the mesh has no triangles")]
    EmptyMesh,
    #[error("the mesh has {len} {attribute} but {num_vertices} vertices")]
    AttributeLength { attribute: &'static str, len: usize, num_vertices: usize },
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {num_vertices} vertices")]
    IndexOutOfBounds { triangle: usize, index: u32, num_vertices: usize },
    #[error("vertex {index} has a non-finite position or normal")]
    NonFiniteVertex { index: usize },
    #[error("textures of format {format:?} cannot be read back as RGBA8")]
    UnsupportedReadbackFormat { format: wgpu::TextureFormat },
    #[error("mapping the readback buffer failed: {0}")]
    BufferMap(#[from] wgpu::BufferAsyncError),
    #[error("reading the mapped readback buffer failed: {0}")]
    MapRange(#[from] wgpu::MapRangeError),
    #[error("waiting for the device failed: {0}")]
    Poll(#[from] wgpu::PollError),
    #[error("wgpu reported an error: {0}")]
    Wgpu(#[from] wgpu::Error),
}
