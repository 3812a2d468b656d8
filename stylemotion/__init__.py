"""Stylemotion core: human captures to humanoid robot motions inside physical limits.

No Qt below this package (the app in ``app/`` is a view of it).
"""
from stylemotion.errors import StylemotionError

__version__ = "0.1.0"
__all__ = ["StylemotionError", "__version__"]
