"""Synthetic place collections with exact ground truth (places, regions, cameras, GPS).

Most of placemine's tests run on these collections: every photo's place, region, camera
(``K``, ``R``, ``t``) and GPS position is known exactly, so retrieval, matching, structure from
motion and geolocation can be scored without hand labels.

The world
---------
* **Regions** are spread over the globe (centres more than 1,000 km apart, one per hemisphere
  quadrant in turn so that N/S and E/W references all occur). Places of one region share
  appearance statistics -- facade palette, window sizes, texture scale, ground pattern, sky
  colours and a distant skyline -- so scene-level geolocation (Gist, colour histograms) can work
  for places it has never seen, while regions differ clearly.
  With ``appearance_overlap > 0`` the tie between look and region becomes statistical, as in
  real photo collections: each place borrows some groups of its style (facade palette, sky,
  ground, lighting, ...) from one other region, so a region's places share a look only on
  average and some places look like another region (see :func:`place_style`).
* **Places** lie within ~80 km of their region's centre. Each is a small 3D scene in a local
  ENU frame in metres (x east, y north, z up, origin at the foot of the main facade): a main
  building (a box with a protruding portico or tower), one to three neighbouring buildings at
  different depths (so the scene is not a single plane), and a textured ground. Textures are
  procedural and multi-scale (windows, signs, strokes, stains, noise) and drawn per place from
  the seed, so SIFT matches many features between views of one place and essentially none
  between places.
* **Photos** are taken from two to four popular viewpoints per place (as in real collections),
  each photo jittered around one, with varied focal length (0.7-1.5 x image width), roll,
  lighting (gain, gamma, colour cast, vignetting), noise, blur and JPEG quality.
  With ``viewpoints = V > 0`` every place has instead V *well-separated* viewpoint clusters
  (for scene summarization): the street front of the place is cut into V equal segments and
  viewpoint k photographs segment k from its own direction (azimuths spread over +-25 degrees)
  and from close enough that a photo of average focal length covers little more than its
  segment, so photos of one viewpoint share most of their points and those of neighbouring
  viewpoints only a strip at the edges, which keeps the place one connected model.
  **Distractors** are photos of random textures belonging to no place.
* **Tags** (``OUT/tags.csv``, as in Flickr/YFCC metadata): each place photo carries its place's
  name with probability 0.7, its region's name with probability 0.4, one to three generic tags
  drawn Zipf-like from a shared list (``travel``, ``vacation``, ...) and, with probability
  0.05, the name of another place (a mislabel); distractors carry generic tags only. Tags
  are separated by spaces or (for some photos) commas.

Rendering
---------
Each textured rectangle is warped into the photo with its exact plane-induced homography
(``cv2.warpPerspective``), after clipping the rectangle to the camera frustum in 3D -- so no
part of a plane behind the camera is ever drawn -- and composited back to front with a per-pixel
depth test (the inverse depth of a plane is affine in pixel coordinates, so the test is exact
and cheap). A mip level per plane keeps distant surfaces from aliasing. The sky and the distant
skyline are functions of the ray direction, hence consistent between views.

Conventions
-----------
``x_cam = R @ X + t`` (world to camera, OpenCV: camera looks along +z, y down), pixel
coordinates with the centre of the top-left pixel at (0, 0) (OpenCV's), ``K`` with the
principal point at ``(width / 2, height / 2)``. EXIF GPS is the camera centre converted from the
place's ENU frame to WGS84 through ECEF (plus optional noise); ground truth stays exact.

Layout on disk::

    OUT/images/<place>/<NNNN>.jpg       place names r<region>_p<k>, e.g. r0_p1
    OUT/images/distractors/<NNNN>.jpg
    OUT/ground_truth.json
    OUT/tags.csv                        columns path (relative to OUT), tags

Everything is deterministic for a seed: each photo's random numbers come from
``(seed, photo index)`` and each place's scene from ``(seed, place index)``, so parallel
rendering gives byte-identical files.

Modules
-------
* :mod:`placemine.synth.geodesy` -- WGS84 geodetic, ECEF and local ENU coordinates;
* :mod:`placemine.synth.cameras` -- pinhole projection, depths, centres, look-at poses;
* :mod:`placemine.synth.styles` -- region and place styles and the procedural textures;
* :mod:`placemine.synth.scene` -- a place's textured planes (:func:`build_scene`);
* :mod:`placemine.synth.render` -- rendering a view and the photographic finish;
* :mod:`placemine.synth.visibility` -- occlusion, surface points, plane homographies;
* :mod:`placemine.synth.exif` -- the EXIF block and JPEG writing;
* :mod:`placemine.synth.time` -- dates over a span, daylight, seasons, lasting changes, events and
  passing occluders (``--time-span``, ``--lasting-changes``, ``--events``, ``--transients``);
* :mod:`placemine.synth.changes` -- the geometry of lasting changes (an added structure, a
  repainted facade) and of an event's stalls and banner;
* :mod:`placemine.synth.generate` -- the world's layout, parallel rendering, files on disk
  (:class:`SynthConfig`, :func:`generate`, :func:`read_ground_truth`).
"""

from __future__ import annotations

from placemine.synth.cameras import (
    camera_center,
    camera_depths,
    look_at,
    project_points,
)
from placemine.synth.exif import (
    IFD_EXIF,
    IFD_GPS,
    SENSOR_WIDTH_MM,
    TAG_DATETIME_ORIGINAL,
    TAG_FOCAL_35MM,
    TAG_FOCAL_LENGTH,
    TAG_FP_UNIT,
    TAG_FP_XRES,
    TAG_FP_YRES,
    TAG_MAKE,
    TAG_MODEL,
    TAG_ORIENTATION,
    TAG_PIXEL_X,
    TAG_PIXEL_Y,
    make_exif,
    save_jpeg,
)
from placemine.synth.generate import (
    DISTRACTOR_DIR,
    GENERIC_TAGS,
    GROUND_TRUTH,
    TAG_MISLABEL_P,
    TAG_PLACE_P,
    TAG_REGION_P,
    TAGS_CSV,
    SynthConfig,
    generate,
    place_name,
    place_origins,
    read_ground_truth,
    region_centers,
    synth_tags,
    texture_detail,
    write_tags_csv,
)
from placemine.synth.geodesy import (
    WGS84_A,
    WGS84_E2,
    WGS84_F,
    ecef_to_geodetic,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
)
from placemine.synth.render import (
    NEAR_M,
    finish_photo,
    render_view,
)
from placemine.synth.scene import (
    Plane,
    Scene,
    build_scene,
)
from placemine.synth.styles import (
    FACADE_PX_PER_M,
    GROUND_PX_PER_M,
    STYLE_GROUPS,
    facade_texture,
    ground_texture,
    place_style,
    random_texture,
    region_style,
)
from placemine.synth.visibility import (
    plane_homography,
    sample_surface_points,
    visible_mask,
)

__all__ = [
    "DISTRACTOR_DIR",
    "FACADE_PX_PER_M",
    "GENERIC_TAGS",
    "GROUND_PX_PER_M",
    "GROUND_TRUTH",
    "IFD_EXIF",
    "IFD_GPS",
    "NEAR_M",
    "Plane",
    "SENSOR_WIDTH_MM",
    "STYLE_GROUPS",
    "Scene",
    "SynthConfig",
    "TAGS_CSV",
    "TAG_DATETIME_ORIGINAL",
    "TAG_FOCAL_35MM",
    "TAG_FOCAL_LENGTH",
    "TAG_FP_UNIT",
    "TAG_FP_XRES",
    "TAG_FP_YRES",
    "TAG_MAKE",
    "TAG_MISLABEL_P",
    "TAG_MODEL",
    "TAG_ORIENTATION",
    "TAG_PIXEL_X",
    "TAG_PIXEL_Y",
    "TAG_PLACE_P",
    "TAG_REGION_P",
    "WGS84_A",
    "WGS84_E2",
    "WGS84_F",
    "build_scene",
    "camera_center",
    "camera_depths",
    "ecef_to_geodetic",
    "enu_to_geodetic",
    "facade_texture",
    "finish_photo",
    "generate",
    "geodetic_to_ecef",
    "geodetic_to_enu",
    "ground_texture",
    "look_at",
    "make_exif",
    "place_name",
    "place_origins",
    "place_style",
    "plane_homography",
    "project_points",
    "random_texture",
    "read_ground_truth",
    "region_centers",
    "region_style",
    "render_view",
    "sample_surface_points",
    "save_jpeg",
    "synth_tags",
    "texture_detail",
    "visible_mask",
    "write_tags_csv",
]
