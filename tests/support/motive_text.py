"""Small synthetic Motive CSV texts (1.23-1.25 layouts) and a writer for them."""

from __future__ import annotations

import codecs

# 1.23: labelled descriptor rows, Rigid Body Marker and Marker sharing the name "Tip:Marker1",
# Mean Marker Error, an occluded rigid body (frame 4), a whole-row blank (frame 5), quoted IDs.
V123 = """\
Format Version,1.23,Take Name,Take 2020-08-03 11.05.00 AM,Take Notes,,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,Capture Start Time,2020-08-03 11.05.00.387 AM,Total Frames in Take,712,Total Exported Frames,712,Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Marker,Marker,Marker
,Name,Tip,Tip,Tip,Tip,Tip,Tip,Tip,Tip,"Tip:Marker1","Tip:Marker1","Tip:Marker1","Tip:Marker1",Tip:Marker1,Tip:Marker1,Tip:Marker1
,ID,"38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D","38A5CB7D",CCF60,CCF60,CCF60
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,Position,Position,Marker Quality,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,,X,Y,Z
3,0.025000,0,0,0,1,0.100000,0.200000,0.300000,0.000105,0.110000,0.210000,0.310000,0.998,0.111000,0.211000,0.311000
4,0.033333,,,,,,,,,0.120000,0.220000,0.320000,0.997,0.121000,0.221000,0.321000
5,0.041667,,,,,,,,,,,,,,,
6,0.050000,0,0,0,-1,0.000000,0.000000,0.000000,0.000000,0.130000,0.230000,0.330000,1.0,,,
"""

# 1.24 with TimeCode (every descriptor row gets an extra empty cell), centimetres.
V124 = """\
Format Version,1.24,Take Name,T,Take Notes,,Capture Frame Rate,100,Export Frame Rate,100,Capture Start Time,2026-01-05 03.26.46.120 下午,Total Frames in Take,3,Total Exported Frames,3,Rotation Type,Quaternion,Length Units,Centimeters,Coordinate Space,Global

,Type,,Marker,Marker,Marker
,Name,,A:m1,A:m1,A:m1
,ID,,FB9B0,FB9B0,FB9B0
,,,Position,Position,Position
Frame,Time (Seconds),TimeCode,X,Y,Z
0,0.000000,15:26:46:12.02,1.5,2.5,3.5
1,0.010000,15:26:46:13.00,,,
2,0.020000,15:26:46:14.01,1.7,2.7,3.7
"""

# 1.25 with the Parent row (8 lines before the data), millimetres, Euler ZYX, non-contiguous and
# non-zero-based frames, marker IDs with a colon.
V125 = """\
Format Version,1.25,Take Name,T,Take Notes,,Capture Frame Rate,240,Export Frame Rate,120,Capture Start Time,2026-01-05 03.26.46.120 PM,Capture Start Frame,87471,Total Frames in Take,9000,Total Exported Frames,4,Rotation Type,ZYX,Length Units,Millimeters,Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Marker,Marker,Marker
,Name,Base,Base,Base,Base,Base,Base,Unlabeled 1000,Unlabeled 1000,Unlabeled 1000
,ID,1,1,1,1,1,1,9F:D842698FB0A611F0,9F:D842698FB0A611F0,9F:D842698FB0A611F0
,Parent,,,,,,,,,
,,Rotation,Rotation,Rotation,Position,Position,Position,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,X,Y,Z,X,Y,Z
72210,601.750000,10,20,30,1,2,3,4,5,6
72211,601.758333,11,21,31,1,2,3,,,
75773,631.441667,12,22,32,1,2,3,4,5,6
75774,631.450000,0,0,0,0,0,0,0,0,0
"""


def write(tmp_path, text: str, name="take.csv", *, crlf=False, bom=False) -> str:
    data = text.replace("\n", "\r\n") if crlf else text
    raw = data.encode("utf-8")
    if bom:
        raw = codecs.BOM_UTF8 + raw
    p = tmp_path / name
    p.write_bytes(raw)
    return str(p)
