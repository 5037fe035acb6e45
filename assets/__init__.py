"""Package data: material tables and object descriptions (data only)."""
from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent
