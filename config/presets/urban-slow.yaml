# Traffic preset "urban-slow": a dense old town at walking and cycling pace (selfsup-motion simulate --preset
# urban-slow; after a rig preset: --preset rig-b --preset urban-slow). World facts only: speeds [m/s] per kind, counts
# of moving actors per 10 s, the ego's cruise speeds and stops.
sim:
  world:
    cars: 12
    trucks: 2
    cyclists: 16
    pedestrians: 60
    car_speed: [3.0, 11.0]
    truck_speed: [3.0, 8.0]
    bus_speed: [3.0, 8.0]
    cyclist_speed: [2.0, 5.5]
  ego:
    cruise_min: 3.0
    max_speed: 9.0
    stop_rate: 1.0
