"""geometry"""

from ._camera import Camera as Camera
from ._intersect import altitude_above_planet as altitude_above_planet
from ._intersect import ray_box as ray_box
from ._intersect import ray_cone as ray_cone
from ._intersect import ray_sphere as ray_sphere
from ._intersect import ray_sphere_about_planet as ray_sphere_about_planet
from ._intersect import safe_reciprocal as safe_reciprocal
from ._intersect import safe_sqrt as safe_sqrt
from ._surfaces import Box as Box
from ._surfaces import Ground as Ground
from ._surfaces import Heightfield as Heightfield
from ._surfaces import Surface as Surface
from ._surfaces import first_hit as first_hit
from ._surfaces import lambertian_radiance as lambertian_radiance
from ._surfaces import occluded as occluded
from ._surfaces import surface_offset as surface_offset
