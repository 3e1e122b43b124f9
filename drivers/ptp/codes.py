"""PTP (ISO 15740) and USB still-image class numbers, as named enums.

Only what this driver and its emulator use; vendor codes that are not listed
still parse (as plain integers) and are printed in hex by :func:`describe`.
Values follow ISO 15740 and libgphoto2's ``ptp.h``.
"""

from __future__ import annotations

from enum import IntEnum


class ContainerType(IntEnum):
    COMMAND = 1
    DATA = 2
    RESPONSE = 3
    EVENT = 4


class Op(IntEnum):
    """Operation codes."""

    GetDeviceInfo = 0x1001
    OpenSession = 0x1002
    CloseSession = 0x1003
    GetStorageIDs = 0x1004
    GetStorageInfo = 0x1005
    GetNumObjects = 0x1006
    GetObjectHandles = 0x1007
    GetObjectInfo = 0x1008
    GetObject = 0x1009
    GetThumb = 0x100A
    DeleteObject = 0x100B
    SendObjectInfo = 0x100C
    SendObject = 0x100D
    InitiateCapture = 0x100E
    FormatStore = 0x100F
    ResetDevice = 0x1010
    PowerDown = 0x1013
    GetDevicePropDesc = 0x1014
    GetDevicePropValue = 0x1015
    SetDevicePropValue = 0x1016
    ResetDevicePropValue = 0x1017
    GetPartialObject = 0x101B
    # Canon EOS
    CANON_EOS_GetPartialObject = 0x9107  # handle, offset, length: as GetPartialObject (ptp.h)
    CANON_EOS_RemoteRelease = 0x910F
    CANON_EOS_SetDevicePropValueEx = 0x9110
    CANON_EOS_SetRemoteMode = 0x9114
    CANON_EOS_SetEventMode = 0x9115
    CANON_EOS_GetEvent = 0x9116
    CANON_EOS_RemoteReleaseOn = 0x9128
    CANON_EOS_RemoteReleaseOff = 0x9129
    # Nikon
    NIKON_Capture = 0x90C0
    NIKON_CheckEvent = 0x90C7
    NIKON_DeviceReady = 0x90C8


class Response(IntEnum):
    """Response codes."""

    Undefined = 0x2000
    OK = 0x2001
    GeneralError = 0x2002
    SessionNotOpen = 0x2003
    InvalidTransactionID = 0x2004
    OperationNotSupported = 0x2005
    ParameterNotSupported = 0x2006
    IncompleteTransfer = 0x2007
    InvalidStorageId = 0x2008
    InvalidObjectHandle = 0x2009
    DevicePropNotSupported = 0x200A
    InvalidObjectFormatCode = 0x200B
    StoreFull = 0x200C
    ObjectWriteProtected = 0x200D
    StoreReadOnly = 0x200E
    AccessDenied = 0x200F
    NoThumbnailPresent = 0x2010
    SelfTestFailed = 0x2011
    PartialDeletion = 0x2012
    StoreNotAvailable = 0x2013
    SpecificationByFormatUnsupported = 0x2014
    NoValidObjectInfo = 0x2015
    InvalidCodeFormat = 0x2016
    UnknownVendorCode = 0x2017
    CaptureAlreadyTerminated = 0x2018
    DeviceBusy = 0x2019
    InvalidParentObject = 0x201A
    InvalidDevicePropFormat = 0x201B
    InvalidDevicePropValue = 0x201C
    InvalidParameter = 0x201D
    SessionAlreadyOpened = 0x201E
    TransactionCancelled = 0x201F
    SpecificationOfDestinationUnsupported = 0x2020


class Event(IntEnum):
    """Event codes (interrupt endpoint), plus the Canon EOS GetEvent record types used here."""

    Undefined = 0x4000
    CancelTransaction = 0x4001
    ObjectAdded = 0x4002
    ObjectRemoved = 0x4003
    StoreAdded = 0x4004
    StoreRemoved = 0x4005
    DevicePropChanged = 0x4006
    ObjectInfoChanged = 0x4007
    DeviceInfoChanged = 0x4008
    RequestObjectTransfer = 0x4009
    StoreFull = 0x400A
    DeviceReset = 0x400B
    StorageInfoChanged = 0x400C
    CaptureComplete = 0x400D
    UnreportedStatus = 0x400E
    CANON_EOS_ObjectAddedEx = 0xC181
    CANON_EOS_PropValueChanged = 0xC189
    CANON_EOS_AvailListChanged = 0xC18A


class DataType(IntEnum):
    """Dataset element types (``0x4000 | t`` is an array of ``t``)."""

    UNDEF = 0x0000
    INT8 = 0x0001
    UINT8 = 0x0002
    INT16 = 0x0003
    UINT16 = 0x0004
    INT32 = 0x0005
    UINT32 = 0x0006
    INT64 = 0x0007
    UINT64 = 0x0008
    INT128 = 0x0009
    UINT128 = 0x000A
    STR = 0xFFFF


ARRAY_MASK = 0x4000


class Prop(IntEnum):
    """Device property codes."""

    BatteryLevel = 0x5001
    ImageSize = 0x5003
    CompressionSetting = 0x5004
    WhiteBalance = 0x5005
    FNumber = 0x5007
    FocusMode = 0x500A
    ExposureMeteringMode = 0x500B
    FlashMode = 0x500C
    ExposureTime = 0x500D
    ExposureProgramMode = 0x500E
    ExposureIndex = 0x500F
    ExposureBiasCompensation = 0x5010
    CaptureDelay = 0x5012
    StillCaptureMode = 0x5013
    # Nikon: shutter speed as numerator << 16 | denominator (libgphoto2 _get_Nikon_ShutterSpeed)
    NIKON_ExposureTime = 0xD100
    # Canon EOS: APEX-like codes, values and allowed lists reported through GetEvent (ptp.h, config.c)
    CANON_EOS_Aperture = 0xD101
    CANON_EOS_ShutterSpeed = 0xD102
    CANON_EOS_ISOSpeed = 0xD103


class Format(IntEnum):
    """Object format codes."""

    Undefined = 0x3000
    Association = 0x3001
    Script = 0x3002
    Text = 0x3004
    UndefinedImage = 0x3800
    EXIF_JPEG = 0x3801
    TIFF_EP = 0x3802
    BMP = 0x3804
    JFIF = 0x3808
    PNG = 0x380B
    TIFF = 0x380D
    TIFF_IT = 0x380E
    JP2 = 0x380F
    CANON_CRW = 0xB101
    CANON_CR2 = 0xB103
    CANON_CR3 = 0xB108


#: Formats :func:`cv2.imdecode` turns into an RGB array.
DECODABLE_FORMATS = frozenset(
    {Format.EXIF_JPEG, Format.JFIF, Format.PNG, Format.TIFF, Format.TIFF_EP, Format.BMP, Format.JP2}
)


class Vendor(IntEnum):
    """DeviceInfo.VendorExtensionID values."""

    NONE = 0x00000000
    EASTMAN_KODAK = 0x00000001
    MICROSOFT = 0x00000006
    NIKON = 0x0000000A
    CANON = 0x0000000B
    PENTAX = 0x0000000D
    FUJI = 0x0000000E
    SONY = 0x00000011
    MTP = 0xFFFFFFFF


class ClassRequest(IntEnum):
    """USB still-image class requests on the control endpoint (bRequest)."""

    CANCEL = 0x64
    GET_EXTENDED_EVENT_DATA = 0x65
    DEVICE_RESET = 0x66
    GET_DEVICE_STATUS = 0x67


#: The still-image interface: class, subclass, protocol.
STILL_IMAGE_CLASS = (6, 1, 1)

#: Object handle / storage id meaning "all".
ALL = 0xFFFFFFFF


def describe(enum: type[IntEnum], code: int) -> str:
    """``'DeviceBusy (0x2019)'``, or ``'0x9a01'`` for a code the enum lacks.

    >>> describe(Response, 0x2019)
    'DeviceBusy (0x2019)'
    >>> describe(Op, 0x9a01)
    '0x9a01'
    """
    try:
        return f"{enum(code).name} (0x{code:04x})"
    except ValueError:
        return f"0x{code:04x}"
