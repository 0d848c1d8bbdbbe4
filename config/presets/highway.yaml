# Traffic preset "highway": three lanes a direction at motorway speeds, no cyclists, pedestrians or parked cars
# (selfsup-motion simulate --preset highway; after a rig preset: --preset rig-b --preset highway). World facts only:
# speeds [m/s] per kind, counts of moving actors per 10 s, the ego's cruise speeds (it neither stops nor turns).
sim:
  world:
    lanes: 3
    cars: 30
    trucks: 8
    cyclists: 0
    pedestrians: 0
    parked_fill: 0.0
    car_speed: [22.0, 36.0]
    truck_speed: [20.0, 25.0]
    bus_speed: [20.0, 25.0]
  ego:
    cruise_min: 22.0
    max_speed: 30.0
    stop_rate: 0.0
    turn_probability: 0.0
