"""The project's MuJoCo scene files (data only). ``SCENE_XML`` is the loco-manipulation scene."""

from pathlib import Path

__all__ = ["SCENE_XML"]

#: Floor, lights, cameras, pick and place tables, the object and the grasp weld (the robot is attached in code).
SCENE_XML: Path = Path(__file__).with_name("g1_table_scene.xml")
