"""Write a triangle mesh as a faceted-BREP STEP file (AP214), for testing the STEP loader.

No library of the stack writes STEP; this writes the smallest valid file OpenCASCADE reads:
one product whose shape is a FACETED_BREP of triangular POLY_LOOPs, in ``unit``.
"""

import numpy as np

SI_PREFIX = {"mm": ".MILLI.", "m": "$"}


def step_text(vertices, faces, unit="mm") -> str:
    """ISO-10303-21 text of a closed triangle mesh: vertices (n, 3), faces (m, 3)."""
    vertices, lines, ids = np.asarray(vertices, float), [], iter(range(1, 10 ** 9))

    def add(text):
        i = next(ids)
        lines.append(f"#{i} = {text};")
        return i

    app = add("APPLICATION_CONTEXT('core data for automotive mechanical design processes')")
    add(f"APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',2000,#{app})")
    pctx = add(f"PRODUCT_CONTEXT('',#{app},'mechanical')")
    product = add(f"PRODUCT('part','part','',(#{pctx}))")
    form = add(f"PRODUCT_DEFINITION_FORMATION('','',#{product})")
    dctx = add(f"PRODUCT_DEFINITION_CONTEXT('part definition',#{app},'design')")
    pdef = add(f"PRODUCT_DEFINITION('design','',#{form},#{dctx})")
    pshape = add(f"PRODUCT_DEFINITION_SHAPE('','',#{pdef})")
    length = add(f"( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT({SI_PREFIX[unit]},.METRE.) )")
    angle = add("( NAMED_UNIT(*) PLANE_ANGLE_UNIT() SI_UNIT($,.RADIAN.) )")
    solid = add("( NAMED_UNIT(*) SI_UNIT($,.STERADIAN.) SOLID_ANGLE_UNIT() )")
    unc = add(f"UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(1.E-07),#{length},"
              "'distance_accuracy_value','')")
    ctx = add(f"( GEOMETRIC_REPRESENTATION_CONTEXT(3) GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT((#{unc})) "
              f"GLOBAL_UNIT_ASSIGNED_CONTEXT((#{length},#{angle},#{solid})) "
              "REPRESENTATION_CONTEXT('',''))")
    points = [add(f"CARTESIAN_POINT('',({x:.9g},{y:.9g},{z:.9g}))") for x, y, z in vertices]
    face_ids = []
    for a, b, c in faces:
        loop = add(f"POLY_LOOP('',(#{points[a]},#{points[b]},#{points[c]}))")
        bound = add(f"FACE_OUTER_BOUND('',#{loop},.T.)")
        normal = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])
        normal = normal / np.linalg.norm(normal)
        ref = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
        ref /= np.linalg.norm(ref)
        place = add("AXIS2_PLACEMENT_3D('',#{},#{},#{})".format(
            points[a], add("DIRECTION('',({:.12g},{:.12g},{:.12g}))".format(*normal)),
            add("DIRECTION('',({:.12g},{:.12g},{:.12g}))".format(*ref))))
        plane = add(f"PLANE('',#{place})")
        face_ids.append(add(f"FACE_SURFACE('',(#{bound}),#{plane},.T.)"))
    shell = add("CLOSED_SHELL('',(" + ",".join(f"#{f}" for f in face_ids) + "))")
    brep = add(f"FACETED_BREP('',#{shell})")
    origin = add("CARTESIAN_POINT('',(0.,0.,0.))")
    zdir, xdir = add("DIRECTION('',(0.,0.,1.))"), add("DIRECTION('',(1.,0.,0.))")
    axis = add(f"AXIS2_PLACEMENT_3D('',#{origin},#{zdir},#{xdir})")
    rep = add(f"FACETED_BREP_SHAPE_REPRESENTATION('',(#{brep},#{axis}),#{ctx})")
    add(f"SHAPE_DEFINITION_REPRESENTATION(#{pshape},#{rep})")
    header = ("ISO-10303-21;\nHEADER;\nFILE_DESCRIPTION((''),'2;1');\n"
              "FILE_NAME('part.step','',(''),(''),'','','');\n"
              "FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));\nENDSEC;\nDATA;\n")
    return header + "\n".join(lines) + "\nENDSEC;\nEND-ISO-10303-21;\n"
