"""The MuJoCo bag world: the tote-bag mesh, the scene, the actions, recording."""
