//! Object silhouette fit (placeholder while the module is written).
