//! [`RenderContext`]: the wgpu device and queue, and the renderers that live as long as they do.

use std::sync::OnceLock;

use super::error::RenderError;
use super::formats::OFFSCREEN_COLOUR_FORMAT;
use super::mesh_renderer::MeshRenderer;
use super::scene::SceneRenderer;

/// A wgpu device and queue plus what the logs need to know about the adapter behind them.
///
/// Cheap to share by reference between threads; create one per process and keep it.
#[derive(Debug)]
pub struct RenderContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_info: wgpu::AdapterInfo,
    /// The background, mesh and overlay pipelines for [`OFFSCREEN_COLOUR_FORMAT`], built on
    /// first use.
    offscreen_scene_renderer: OnceLock<SceneRenderer>,
}

impl RenderContext {
    /// A device with no window, for offscreen rendering, command-line screenshots and tests.
    ///
    /// Backends come from the environment (`WGPU_BACKEND=vulkan|gl|…`, default: all).
    /// Among the adapters found, CPU ones (Mesa's lavapipe/llvmpipe) are tried first so that
    /// images are the same on every machine; after those, discrete, integrated, virtual, other.
    /// The device is requested with WebGL2-level ("downlevel") limits, raised to the adapter's
    /// texture size limits.
    ///
    /// Fails with [`RenderError::NoAdapter`], whose message says how to install lavapipe, when no
    /// adapter exists at all: it never pretends to work.
    pub fn new_headless() -> Result<Self, RenderError> {
        let descriptor = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        let backends = descriptor.backends;
        let instance = wgpu::Instance::new(descriptor);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        // A stable sort keeps the backend order wgpu reports (Vulkan before GL) within a type.
        adapters.sort_by_key(|adapter| device_type_rank(adapter.get_info().device_type));

        let mut last_error = None;
        for adapter in adapters {
            match Self::from_adapter(&adapter) {
                Ok(context) => return Ok(context),
                Err(error) => last_error = Some(error),
            }
        }
        Err(last_error.unwrap_or_else(|| RenderError::NoAdapter { backends: format!("{backends:?}") }))
    }

    /// Requests a device from `adapter` with downlevel limits.
    pub fn from_adapter(adapter: &wgpu::Adapter) -> Result<Self, RenderError> {
        let adapter_info = adapter.get_info();
        let descriptor = wgpu::DeviceDescriptor {
            label: Some("grasphoi render device"),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&descriptor))
            .map_err(|source| RenderError::RequestDevice { adapter: adapter_info.name.clone(), source })?;
        Ok(Self::from_device(device, queue, adapter_info))
    }

    /// Wraps a device somebody else created (for example the editor window's).
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, adapter_info: wgpu::AdapterInfo) -> Self {
        Self { device, queue, adapter_info, offscreen_scene_renderer: OnceLock::new() }
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// Name, backend, device type and driver of the adapter in use.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.adapter_info
    }

    /// One line for logs, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) [Vulkan, Cpu, driver llvmpipe]`.
    pub fn adapter_summary(&self) -> String {
        let wgpu::AdapterInfo { name, backend, device_type, driver, driver_info, .. } = &self.adapter_info;
        format!("{name} [{backend:?}, {device_type:?}, driver {driver} {driver_info}]")
    }

    /// The mesh pipeline for offscreen targets ([`OFFSCREEN_COLOUR_FORMAT`]): the one inside
    /// [`Self::offscreen_scene_renderer`].
    pub fn offscreen_mesh_renderer(&self) -> &MeshRenderer {
        self.offscreen_scene_renderer().mesh_renderer()
    }

    /// The background, mesh and overlay pipelines for offscreen targets
    /// ([`OFFSCREEN_COLOUR_FORMAT`]), built once.
    pub fn offscreen_scene_renderer(&self) -> &SceneRenderer {
        self.offscreen_scene_renderer
            .get_or_init(|| SceneRenderer::new(&self.device, OFFSCREEN_COLOUR_FORMAT))
    }
}

/// Order in which adapter types are tried: CPU first, for images that are the same everywhere.
fn device_type_rank(device_type: wgpu::DeviceType) -> u8 {
    match device_type {
        wgpu::DeviceType::Cpu => 0,
        wgpu::DeviceType::DiscreteGpu => 1,
        wgpu::DeviceType::IntegratedGpu => 2,
        wgpu::DeviceType::VirtualGpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}
