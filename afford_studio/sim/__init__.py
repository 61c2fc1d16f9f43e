"""SAPIEN 3 simulation: the Panda, objects, an RGB-D camera, and the OpenDoor / PullDrawer tasks."""
