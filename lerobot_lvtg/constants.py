"""Names shared across the package, defined once. LeRobot's own keys come from `lerobot.utils.constants`."""

from lerobot.utils.constants import OBS_IMAGES

# Camera names of the two LVTG fingers, as used in robot configs (`--robot.cameras`) and datasets.
TACTILE_LEFT = "tactile_left"
TACTILE_RIGHT = "tactile_right"
# A camera whose name starts with this prefix is treated as tactile by default.
TACTILE_CAMERA_PREFIX = "tactile"
TACTILE_IMAGE_PREFIX = f"{OBS_IMAGES}.{TACTILE_CAMERA_PREFIX}"


def is_tactile_key(key: str, prefix: str = TACTILE_IMAGE_PREFIX) -> bool:
    """Whether a dataset/policy feature key is a tactile image stream (`observation.images.tactile*`)."""
    return key.startswith(prefix)


def camera_key(camera: str) -> str:
    """`tactile_left` -> `observation.images.tactile_left` (the dataset feature key of a camera)."""
    return f"{OBS_IMAGES}.{camera}"


def camera_name(key: str) -> str:
    """`observation.images.tactile_left` -> `tactile_left` (the name calibrations are stored under)."""
    prefix = f"{OBS_IMAGES}."
    return key[len(prefix) :] if key.startswith(prefix) else key


# Whether tactile frames get the contact enhancement, for the encoder, the policy and their scripts
# (`lerobot_lvtg.datasets.tactile_enhancement.resolve_tactile_enhancement`).
TACTILE_ENHANCE_MODES = ("auto", "always", "never")


# File types read as recorded frames (calibration images, a camera's folder source) and as videos.
IMAGE_FILE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_FILE_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v")
