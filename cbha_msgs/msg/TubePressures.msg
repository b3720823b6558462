# Gauge pressures of every tube chamber, and of the supply (compressor), measured by the driver.
std_msgs/Header header

# Chamber gauge pressure per tube [Pa], same order as TubeLengths.lengths.
float64[] pressures
# Commanded regulator pressure per tube [Pa], same order.
float64[] commanded_pressures
# Supply (compressor) gauge pressure [Pa]; the CBHA compressor delivers at most 2e5 Pa (2 bar).
float64 supply_pressure
