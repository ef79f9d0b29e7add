%YAML 1.2
---
K1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 770., 0., 454.60499999999996, 0., 770., 338.61499999999995,
       0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
K2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 768.77499999999998, 0., 452.25999999999993, 0.,
       768.77499999999998, 340.435, 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 0.99995995030821716, -0.0021151925604805362,
       -0.0086961911214004182, 0.0020847427948179611,
       0.99999167006410605, -0.0035090810591141873,
       0.0087035410648362132, 0.0034908111997166424, 0.99995603033838476 ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -100.00047242809839, -0.56057681263970172,
       -0.27160227220049127 ]
image_size: !!opencv-matrix
   rows: 1
   cols: 2
   dt: d
   data: [ 907., 680. ]
created_by: lunarviz demo (true rig)
