"""The Ray engine: `placerec serve --engine ray` (Ray Serve) and `placerec batch --engine ray` (Ray Data).

Optional (the `cluster` extra); nothing outside this package imports ray, and the commands import this
package only when asked for ``--engine ray``, so the default install and `placerec serve` stay Ray-free.
"""
