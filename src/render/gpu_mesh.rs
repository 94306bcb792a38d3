//! Mesh data on the CPU side ([`CpuMesh`]) and its uploaded form ([`GpuMesh`]).

use glam::Vec3;
use wgpu::util::DeviceExt as _;

use super::error::RenderError;
use super::formats::Rgba8;
use crate::geometry::{Aabb, TriMesh};

/// What the mesh pipeline draws: per-vertex positions, normals and colours, and triangles.
///
/// Positions and normals are in the mesh's own (object) frame. Normals need not be unit length
/// (the shader normalises), and their sign does not matter (both sides are lit).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CpuMesh {
    /// One entry per vertex, metres.
    pub positions: Vec<Vec3>,
    /// One entry per vertex.
    pub normals: Vec<Vec3>,
    /// One entry per vertex. Alpha is written through unblended; the pipeline is opaque.
    pub colours: Vec<Rgba8>,
    /// One entry per face: three indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
}

impl CpuMesh {
    /// `mesh` with its shading normals ([`TriMesh::shading_normals`]) and one colour for every
    /// vertex.
    ///
    /// Never panics: if `mesh` has out-of-range indices, the normals are left zero and
    /// [`Self::sanity_check`] (called by [`GpuMesh::new`]) reports the bad index.
    pub fn from_tri_mesh(mesh: &TriMesh, colour: Rgba8) -> Self {
        let num_vertices = mesh.positions.len();
        let indices_valid = mesh.triangles.iter().flatten().all(|&i| (i as usize) < num_vertices);
        let normals = if indices_valid { mesh.shading_normals() } else { vec![Vec3::ZERO; num_vertices] };
        Self {
            positions: mesh.positions.clone(),
            normals,
            colours: vec![colour; mesh.positions.len()],
            triangles: mesh.triangles.clone(),
        }
    }

    /// `mesh` with one colour per vertex (`colours` must have one entry per vertex; checked by
    /// [`Self::sanity_check`]).
    pub fn from_tri_mesh_with_colours(mesh: &TriMesh, colours: Vec<Rgba8>) -> Self {
        Self { colours, ..Self::from_tri_mesh(mesh, [0; 4]) }
    }

    /// Checks what the upload relies on: triangles exist, attributes have one entry per vertex,
    /// indices are in range and positions and normals are finite.
    pub fn sanity_check(&self) -> Result<(), RenderError> {
        let Self { positions, normals, colours, triangles } = self;
        let num_vertices = positions.len();
        if triangles.is_empty() {
            return Err(RenderError::EmptyMesh);
        }
        for (attribute, len) in [("normals", normals.len()), ("colours", colours.len())] {
            if len != num_vertices {
                return Err(RenderError::AttributeLength { attribute, len, num_vertices });
            }
        }
        if let Some(index) =
            (0..num_vertices).find(|&i| !(positions[i].is_finite() && normals[i].is_finite()))
        {
            return Err(RenderError::NonFiniteVertex { index });
        }
        for (triangle, tri) in triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= num_vertices) {
                return Err(RenderError::IndexOutOfBounds { triangle, index, num_vertices });
            }
        }
        Ok(())
    }
}

/// The vertex layout of the mesh pipeline (`shaders/mesh.wgsl`, `VertexIn`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct MeshVertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub colour: [u8; 4],
}

impl MeshVertex {
    pub const ATTRIBUTES: [wgpu::VertexAttribute; 3] =
        wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Unorm8x4];

    pub fn layout() -> wgpu::VertexBufferLayout<'static> {
        wgpu::VertexBufferLayout {
            array_stride: size_of::<Self>() as wgpu::BufferAddress,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &Self::ATTRIBUTES,
        }
    }
}

/// A [`CpuMesh`] uploaded to vertex and index buffers. Immutable; upload again to change it.
#[derive(Clone, Debug)]
pub struct GpuMesh {
    pub(crate) vertex_buffer: wgpu::Buffer,
    pub(crate) index_buffer: wgpu::Buffer,
    pub(crate) index_count: u32,
    aabb: Aabb,
}

impl GpuMesh {
    /// Uploads `mesh` after [`CpuMesh::sanity_check`].
    pub fn new(device: &wgpu::Device, mesh: &CpuMesh) -> Result<Self, RenderError> {
        mesh.sanity_check()?;
        let vertices: Vec<MeshVertex> = (0..mesh.positions.len())
            .map(|i| MeshVertex {
                position: mesh.positions[i].to_array(),
                normal: mesh.normals[i].to_array(),
                colour: mesh.colours[i],
            })
            .collect();
        let vertex_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh vertices"),
            contents: bytemuck::cast_slice(&vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let index_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh indices"),
            contents: bytemuck::cast_slice(&mesh.triangles),
            usage: wgpu::BufferUsages::INDEX,
        });
        let aabb = Aabb::from_points(mesh.positions.iter().copied()).ok_or(RenderError::EmptyMesh)?;
        Ok(Self { vertex_buffer, index_buffer, index_count: 3 * mesh.triangles.len() as u32, aabb })
    }

    /// Box around the vertices, object frame.
    pub fn aabb(&self) -> Aabb {
        self.aabb
    }

    pub fn num_triangles(&self) -> u32 {
        self.index_count / 3
    }
}
