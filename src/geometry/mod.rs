//! Geometry core: triangle meshes and the queries every stage and metric stands on.
//!
//! - [`mesh`]: [`TriMesh`] with a sanity check, normals, welding, boundary capping, primitives.
//! - [`kdtree`]: a static 3-D kd-tree: nearest and k-nearest distances between point sets.
//! - [`load`]: GLB/glTF, OBJ and PLY ([`ply`]) loaders, hardened against hostile files (checked accessors,
//!   node forests, URIs confined to the glTF's folder).
//! - [`save`]: OBJ and binary glTF writers and atomic file writes.
//! - [`sample`]: area-uniform, seeded surface sampling.
//! - [`query`]: BVH queries through parry3d: closest point on a mesh, all hits along a ray.
//! - [`winding`]: generalized winding numbers, exact and hierarchical.
//! - [`sdf`]: signed distance (closest point + winding sign) and the object SDF grid.

mod bvh;
pub mod kdtree;
pub mod load;
pub mod mesh;
pub mod ply;
pub mod query;
pub mod sample;
pub mod save;
pub mod sdf;
pub mod winding;

pub use load::{LoadError, LoadOptions, LoadWarning, load_mesh, load_mesh_bytes, load_mesh_with_warnings};
pub use mesh::{Aabb, MAX_QUERY_COORDINATE, MeshError, SurfacePoint, TriMesh};
pub use query::{ClosestPoint, MeshBvh, RayHit};
pub use sample::{SurfaceSample, sample_surface};
pub use sdf::{MeshSdf, ScaledSdf, SdfGrid, SdfGridOptions, SignedDistance};
pub use winding::WindingNumber;
