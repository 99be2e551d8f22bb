//! A small ray tracer for showing recovered materials on other objects (issue 9, the
//! paper's Fig. 3): meshes, a BVH, views and a direct-lighting tracer that a [`trace::Shader`]
//! plugs into.
//!
//! - [`mesh`]: validated indexed triangle meshes; OBJ (tobj), sphere, torus, Utah teapot;
//!   normalisation into the scene and refinement.
//! - [`bvh`]: a binned-SAH bounding volume hierarchy with watertight ray–triangle tests;
//!   closest hit and any hit.
//! - [`camera`]: [`camera::View`], the primary ray of any (sub)pixel: a look-at pinhole, or
//!   the capture camera (`spherefit::geometry::Camera`, distortion included).
//! - [`trace`]: [`trace::render`], per pixel and sub-sample: primary ray, closest hit, one
//!   shadow ray per point light, the shader's radiance; parallel and deterministic.
//!
//! Everything is f64 (the only f32 is the output image). The scene frame is the capture
//! camera's axes (x right, y up, z toward the viewer) with the origin at the captured
//! sphere's centre, in mm; meshes are normalised to a bounding radius of
//! [`mesh::SCENE_RADIUS_MM`] there. The engine itself only needs one consistent length
//! unit.

// Comparisons are written `!(x > y)` on purpose throughout (as in the core): a NaN must
// fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod bvh;
pub mod camera;
pub mod mesh;
mod teapot;
pub mod trace;
mod v3;
