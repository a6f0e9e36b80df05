//! The rapier scene of one simulation: terrain heightfield, sidewalk mesh, static objects, the
//! ego and the traffic bodies, each collider tagged with what it is.
//!
//! rapier 0.36 speaks glam `f32`; this module is the only place that converts from the
//! crate's nalgebra `f64` poses.

use nalgebra::{Isometry3, Vector3};
use rapier3d::glamx::{Pose3, Quat, Vec3};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, PhysicsWorld, QueryFilter, QueryPipeline, Ray, RigidBodyBuilder,
    RigidBodyHandle,
};
use spatial::{AxisConvention, Pose};

use crate::objects::{CAR_LENGTH_M, Material, ObjectKind, Pattern, Shape, car_parts};
use crate::vehicle::VehicleConfig;
use crate::world::World;

/// What a collider is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Tag {
    /// The terrain.
    Ground,
    /// Raised sidewalks and kerbs.
    Sidewalk,
    /// A static object.
    Object(ObjectKind, u32),
    /// A traffic vehicle.
    Traffic(u32),
    /// The ego vehicle.
    Ego,
}

const KINDS: [ObjectKind; 6] = [
    ObjectKind::Building,
    ObjectKind::Wall,
    ObjectKind::Pole,
    ObjectKind::Trunk,
    ObjectKind::Canopy,
    ObjectKind::ParkedCar,
];

impl Tag {
    fn code(self) -> (u8, u32) {
        match self {
            Self::Ground => (1, 0),
            Self::Sidewalk => (2, 0),
            Self::Traffic(id) => (3, id),
            Self::Ego => (4, 0),
            Self::Object(kind, id) => {
                #[expect(clippy::cast_possible_truncation, reason = "six kinds")]
                let k = KINDS.iter().position(|k| *k == kind).unwrap_or(0) as u8;
                (10 + k, id)
            }
        }
    }

    /// The user data of a collider with this tag and material.
    pub(crate) fn user_data(self, material: u32) -> u128 {
        let (c, id) = self.code();
        u128::from(c) | (u128::from(id) << 8) | (u128::from(material) << 40)
    }

    /// The tag and material of a collider's user data.
    pub(crate) fn decode(user_data: u128) -> (Self, u32) {
        let c = (user_data & 0xFF) as u8;
        let id = ((user_data >> 8) & 0xFFFF_FFFF) as u32;
        let material = ((user_data >> 40) & 0xFFFF_FFFF) as u32;
        let tag = match c {
            1 => Self::Ground,
            2 => Self::Sidewalk,
            3 => Self::Traffic(id),
            4 => Self::Ego,
            k => Self::Object(KINDS[usize::from(k.saturating_sub(10)).min(KINDS.len() - 1)], id),
        };
        (tag, material)
    }
}

/// Material ids of the two ground surfaces (their colour comes from the surface map).
pub(crate) const GROUND_MATERIAL: u32 = 0;
/// Material id of the sidewalks.
pub(crate) const SIDEWALK_MATERIAL: u32 = 1;

/// A ray's first surface.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hit {
    /// Distance along the (unit) ray, metres.
    pub(crate) t: f64,
    /// Unit normal facing the ray's origin.
    pub(crate) normal: Vector3<f64>,
    pub(crate) tag: Tag,
    pub(crate) material: u32,
}

/// The static content of a scene.
pub(crate) struct Parts<'a> {
    pub(crate) terrain: &'a crate::terrain::Terrain,
    pub(crate) sidewalks: &'a [crate::objects::Mesh],
    pub(crate) objects: &'a [crate::objects::StaticObject],
    pub(crate) palette: &'a crate::appearance::Palette,
}

/// One simulation's physics.
pub(crate) struct Scene {
    pub(crate) physics: PhysicsWorld,
    /// The ground, intersected analytically by sensor rays.
    pub(crate) terrain: crate::terrain::Terrain,
    pub(crate) materials: Vec<Material>,
    pub(crate) ego_body: RigidBodyHandle,
    pub(crate) ego_collider: ColliderHandle,
    /// Half extents of the ego's collision box, metres (x forward, y left, z up).
    pub(crate) ego_half_extents_m: [f64; 3],
    /// The box centre in the ego's ISO body frame (origin: rear axle on the ground).
    pub(crate) ego_box_offset_m: [f64; 3],
    pub(crate) traffic_bodies: Vec<RigidBodyHandle>,
}

/// `f64` → `f32` for rapier.
#[expect(
    clippy::cast_possible_truncation,
    reason = "world coordinates of a town fit f32 to 0.1 mm"
)]
pub(crate) fn vec3(v: Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.y as f32, v.z as f32)
}

/// nalgebra pose → rapier pose.
#[expect(clippy::cast_possible_truncation, reason = "see `vec3`")]
pub(crate) fn pose3(p: &Isometry3<f64>) -> Pose3 {
    let q = p.rotation.quaternion();
    Pose3::from_parts(
        vec3(p.translation.vector),
        Quat::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// A pose whose frame uses ISO axes (x forward, y left, z up) from one that uses SSIL axes.
#[must_use]
pub(crate) fn iso_from_ssil_body(world_from_ssil: &Pose) -> Pose {
    world_from_ssil * AxisConvention::Iso8855.to_from_pose(AxisConvention::Ssil)
}

#[expect(clippy::cast_possible_truncation, reason = "yaw of a town object")]
fn yaw_quat(yaw: f64) -> Quat {
    Quat::from_rotation_z(yaw as f32)
}

impl Scene {
    /// The static town, the ego and `traffic` cars (their paint colours), ready to step.
    pub(crate) fn build(
        world: &World,
        vehicle: &VehicleConfig,
        traffic_paint: &[crate::appearance::Rgb],
    ) -> Self {
        Self::assemble(
            &Parts {
                terrain: &world.terrain,
                sidewalks: &world.sidewalks,
                objects: &world.objects,
                palette: &world.palette,
            },
            vehicle,
            traffic_paint,
        )
    }

    /// A scene from explicit parts (analytic test scenes use it directly).
    pub(crate) fn assemble(
        parts: &Parts<'_>,
        vehicle: &VehicleConfig,
        traffic_paint: &[crate::appearance::Rgb],
    ) -> Self {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vec3::new(0.0, 0.0, -9.81);
        let mut materials = vec![
            Material {
                albedo: parts.palette.ground,
                pattern: Pattern::Flat,
                reflectivity: 0.3,
            },
            Material {
                albedo: parts.palette.sidewalk,
                pattern: Pattern::Flat,
                reflectivity: 0.35,
            },
        ];
        // The terrain is analytic (see `Scene::cast`); sidewalks are meshes.
        for mesh in parts.sidewalks {
            let verts = mesh
                .vertices
                .iter()
                .map(|v| vec3(Vector3::new(v[0], v[1], v[2])))
                .collect();
            if let Ok(m) = ColliderBuilder::trimesh(verts, mesh.triangles.clone()) {
                physics.insert_collider(m.user_data(Tag::Sidewalk.user_data(SIDEWALK_MATERIAL)), None);
            }
        }
        // Static objects.
        for o in parts.objects {
            #[expect(clippy::cast_possible_truncation, reason = "fewer than 2^32 materials")]
            let mat = materials.len() as u32;
            materials.push(o.material);
            let centre = vec3(o.centre_m);
            #[expect(
                clippy::cast_possible_truncation,
                reason = "f64 → f32 on purpose: rapier's shapes are f32 (sizes of town objects)"
            )]
            let builder = match o.shape {
                Shape::Box(h) => ColliderBuilder::cuboid(h[0] as f32, h[1] as f32, h[2] as f32)
                    .position(Pose3::from_parts(centre, yaw_quat(o.yaw_rad))),
                Shape::Cylinder {
                    radius_m,
                    half_height_m,
                } => ColliderBuilder::cylinder(half_height_m as f32, radius_m as f32).position(
                    Pose3::from_parts(centre, Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)),
                ),
                Shape::Ball(r) => ColliderBuilder::ball(r as f32).translation(centre),
            };
            physics.insert_collider(builder.user_data(Tag::Object(o.kind, o.id).user_data(mat)), None);
        }
        // The ego: a kinematic box above its ground clearance.
        let b = &vehicle.body;
        let box_h = (b.height_m - b.ground_clearance_m) / 2.0;
        let ego_half_extents_m = [b.length_m / 2.0, b.width_m / 2.0, box_h];
        let ego_box_offset_m = [
            b.length_m / 2.0 - b.rear_overhang_m,
            0.0,
            b.ground_clearance_m + box_h,
        ];
        let ego_body = physics.insert_body(RigidBodyBuilder::kinematic_position_based());
        #[expect(
            clippy::cast_possible_truncation,
            reason = "f64 → f32 on purpose: rapier's shapes are f32 (the ego's box)"
        )]
        let ego_collider = physics.insert_collider(
            ColliderBuilder::cuboid(
                ego_half_extents_m[0] as f32,
                ego_half_extents_m[1] as f32,
                ego_half_extents_m[2] as f32,
            )
            .translation(vec3(Vector3::from(ego_box_offset_m)))
            .user_data(Tag::Ego.user_data(0)),
            Some(ego_body),
        );
        // Traffic.
        let mut traffic_bodies = Vec::with_capacity(traffic_paint.len());
        for (i, paint) in traffic_paint.iter().enumerate() {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "at most 200 cars (validated) and fewer than 2^32 materials"
            )]
            let (id, mat) = (i as u32, materials.len() as u32);
            materials.push(Material {
                albedo: *paint,
                pattern: Pattern::Flat,
                reflectivity: 0.6,
            });
            let body = physics.insert_body(RigidBodyBuilder::kinematic_position_based());
            for (offset, half) in car_parts() {
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "f64 → f32 on purpose: rapier's shapes are f32 (a car's parts)"
                )]
                let c = ColliderBuilder::cuboid(half[0] as f32, half[1] as f32, half[2] as f32)
                    .translation(vec3(Vector3::from(offset)))
                    .user_data(Tag::Traffic(id).user_data(mat));
                physics.insert_collider(c, Some(body));
            }
            traffic_bodies.push(body);
        }
        let _ = CAR_LENGTH_M;
        Self {
            physics,
            terrain: parts.terrain.clone(),
            materials,
            ego_body,
            ego_collider,
            ego_half_extents_m,
            ego_box_offset_m,
            traffic_bodies,
        }
    }

    /// A query pipeline that ignores the ego (one per rayon task: the filter is not `Sync`).
    pub(crate) fn sensor_queries(&self) -> QueryPipeline<'_> {
        self.physics
            .query_pipeline_with_filter(QueryFilter::default().exclude_collider(self.ego_collider))
    }

    /// The first surface along the unit ray `origin + t · dir`, `t ≤ max_t`: the analytic
    /// terrain or a rapier collider, whichever is nearer.
    pub(crate) fn cast(
        &self,
        qp: &QueryPipeline<'_>,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_t: f64,
    ) -> Option<Hit> {
        let ground = self.terrain.ray_hit(origin, dir, max_t);
        let limit = ground.map_or(max_t, |g| g.0);
        let ray = Ray::new(vec3(*origin), vec3(*dir));
        #[expect(
            clippy::cast_possible_truncation,
            reason = "f64 → f32 on purpose: rapier casts rays in f32 (a distance in metres)"
        )]
        if let Some((handle, toi)) = qp.cast_ray(&ray, limit as f32, true)
            && let Some(c) = self.physics.colliders.get(handle)
            && let Some(hit) =
                c.shape()
                    .cast_ray_and_get_normal(c.position(), &ray, toi * 1.0001 + 1e-4, true)
        {
            let (tag, material) = Tag::decode(c.user_data);
            let mut normal = Vector3::new(
                f64::from(hit.normal.x),
                f64::from(hit.normal.y),
                f64::from(hit.normal.z),
            );
            if normal.dot(dir) > 0.0 {
                normal = -normal;
            }
            return Some(Hit {
                t: f64::from(hit.time_of_impact),
                normal,
                tag,
                material,
            });
        }
        ground.map(|(t, normal)| Hit {
            t,
            normal,
            tag: Tag::Ground,
            material: GROUND_MATERIAL,
        })
    }

    /// Moves the ego's body to `world_from_ego` (SSIL axes) at the end of the next step.
    pub(crate) fn set_ego(&mut self, world_from_ego_ssil: &Pose) {
        let p = pose3(&iso_from_ssil_body(world_from_ego_ssil));
        if let Some(b) = self.physics.bodies.get_mut(self.ego_body) {
            b.set_next_kinematic_position(p);
        }
    }

    /// Moves traffic car `i` (ISO body axes, origin at its centre on the ground).
    pub(crate) fn set_traffic(&mut self, i: usize, world_from_car_iso: &Pose) {
        let p = pose3(world_from_car_iso);
        if let Some(b) = self
            .traffic_bodies
            .get(i)
            .and_then(|h| self.physics.bodies.get_mut(*h))
        {
            b.set_next_kinematic_position(p);
        }
    }

    /// Places every kinematic body at its next position and refreshes the query structures.
    pub(crate) fn step(&mut self) {
        self.physics.step();
    }

    /// What the ego's box overlaps at `world_from_ego` (SSIL axes): static objects and traffic,
    /// not the ground or the sidewalks (they are lower than the ground clearance). Sorted.
    pub(crate) fn ego_contacts(&self, world_from_ego_ssil: &Pose) -> Vec<Tag> {
        let iso = iso_from_ssil_body(world_from_ego_ssil);
        let centre = iso * nalgebra::Point3::from(Vector3::from(self.ego_box_offset_m));
        let pose = Isometry3::from_parts(nalgebra::Translation3::from(centre.coords), iso.rotation);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "f64 → f32 on purpose: rapier's shapes are f32 (the ego's box)"
        )]
        let shape = rapier3d::parry::shape::Cuboid::new(Vec3::new(
            self.ego_half_extents_m[0] as f32,
            self.ego_half_extents_m[1] as f32,
            self.ego_half_extents_m[2] as f32,
        ));
        let filter = QueryFilter::default().exclude_collider(self.ego_collider);
        let qp = self.physics.query_pipeline_with_filter(filter);
        let mut tags: Vec<Tag> = qp
            .intersect_shape(pose3(&pose), &shape)
            .map(|(_, c)| Tag::decode(c.user_data).0)
            .filter(|t| matches!(t, Tag::Object(..) | Tag::Traffic(_)))
            .collect();
        tags.sort_by_key(|t| t.code());
        tags.dedup();
        tags
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_round_trip() {
        for t in [
            Tag::Ground,
            Tag::Sidewalk,
            Tag::Ego,
            Tag::Traffic(77),
            Tag::Object(ObjectKind::Canopy, 123_456),
            Tag::Object(ObjectKind::Building, 1),
        ] {
            assert_eq!(Tag::decode(t.user_data(4242)), (t, 4242));
        }
    }
}
