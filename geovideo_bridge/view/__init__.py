"""`gvb view`: a packed file as a self-contained WebGL2 player page."""

from .player import BUDGET, Page, build_page, choose_level, page_estimate, write_page

__all__ = ["BUDGET", "Page", "build_page", "choose_level", "page_estimate", "write_page"]
