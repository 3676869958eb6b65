"""Videos of a trained policy's evaluation episodes (``python -m experiments.render``): ``replay``
re-runs them, ``frames`` draws MuJoCo states through ``gl_backend``'s OpenGL, ``spots_animation``
draws spots with matplotlib, ``video`` writes MP4 / GIF and PNG stills."""
