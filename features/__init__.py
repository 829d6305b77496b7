"""Modelling of heterogeneous objects: materials, material functions, the heterogeneous feature tree.

The only layer that talks to OpenCASCADE (OCP / build123d / cadquery).
"""
