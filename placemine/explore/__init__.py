"""The explorer: offline HTML pages of a collection (``placemine explore``), the figures the
notebooks draw, exports that need several packages (GeoJSON) and a headless-browser check."""

from placemine.explore.pages import build_explorer

__all__ = ["build_explorer"]
