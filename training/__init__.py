"""Training-side code of Sextant: synthetic BOP data, the bundled models, export and evaluation.

Lives apart from ``service/``; needs the ``[train]`` extra (torch, moderngl, glcontext) and
Mesa EGL.
"""
