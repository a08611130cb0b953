//! Where robots are: GPS geolocation of detections, NMEA parsing, drone altitude from objects of known size.
