"""Build hook: the top-level ``scenes/`` folder (the source of the Mitsuba scenes) is copied into the wheel as
``tilegen_mi/scenes/``, so an installed package finds its scenes without a checkout. Editable installs keep
reading ``scenes/`` from the checkout (see ``tilegen_mi.paths.scenes_dir``). All metadata is in pyproject.toml."""
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

SCENE_PATTERNS = ("*.xml", "bsdfs/*.xml", "lights/*.xml", "textures/*.exr")


class build_py_with_scenes(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        src = Path(__file__).resolve().parent / "scenes"
        files = sorted(f for pat in SCENE_PATTERNS for f in src.glob(pat))
        if not (src / "flash.xml").is_file() or not files:
            raise SystemExit(f"setup.py: {src} is missing or has no scenes; build from a complete checkout")
        dst = Path(self.build_lib) / "tilegen_mi" / "scenes"
        for f in files:
            target = dst / f.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, target)
            self._scene_outputs.append(str(target))

    def initialize_options(self):
        super().initialize_options()
        self._scene_outputs = []

    def get_outputs(self, *args, **kw):
        return super().get_outputs(*args, **kw) + list(self._scene_outputs)


setup(cmdclass={"build_py": build_py_with_scenes})
