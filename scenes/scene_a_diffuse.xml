<?xml version="1.0" encoding="utf-8"?>
<!-- Scene (a): diffuse Utah teapot and torus on a ground plane under the
     order-5 band-limited environment env_bl5 (SH coefficients in
     assets/env_bl5_sh.npy, world z-up convention of mi_shprod.sh).
     World is z-up; the envmap has the identity to_world on purpose (see
     mi_shprod/scenegen/envmaps.py). Regenerate assets: python -m mi_shprod.scenegen -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="integrator" value="shprt"/>
    <default name="envmap" value="assets/env_bl5.exr"/>
    <!-- the envmap is painted in world axes (z up, identity to_world): `python -m mi_shprod relight`
         turns it about world z (its default is the envmap's own up axis, local +y) -->
    <default name="relight_axis" value="0, 0, 1"/>

    <integrator type="$integrator"/>

    <sensor type="perspective" id="camera">
        <float name="fov" value="38"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="1.0, -4.8, 2.4" target="0.45, 0, 0.3" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="envmap" id="envmap">
        <string name="filename" value="$envmap"/>
    </emitter>

    <shape type="ply" id="teapot">
        <string name="filename" value="assets/teapot.ply"/>
        <transform name="to_world">
            <scale value="0.3"/>
            <rotate z="1" angle="-20"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.75, 0.55, 0.35"/>
        </bsdf>
    </shape>

    <shape type="ply" id="torus">
        <string name="filename" value="assets/torus.ply"/>
        <transform name="to_world">
            <scale value="0.38"/>
            <translate x="1.5" y="-0.6" z="0.133"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.25, 0.55, 0.35"/>
        </bsdf>
    </shape>

    <shape type="ply" id="plane">
        <string name="filename" value="assets/plane.ply"/>
        <transform name="to_world">
            <scale value="4"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
        </bsdf>
    </shape>
</scene>
