"""Monte Carlo campaigns on Dask: thousands of dispersed flights, on one machine or a
cluster (``arc-sitl campaign``). ``spec`` reads the campaign file and draws each flight's
values, ``flight`` is what a worker runs, ``store`` keeps the rows, ``report`` sums them up,
``run`` drives the cluster."""
